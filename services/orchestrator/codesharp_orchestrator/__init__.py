"""The CODE-SHARP loop on Ray: actors, the orchestrator (Algorithm 1) and ``codesharp run``."""
