"""The CODE-SHARP loop on Ray: the actors and their topology, the orchestrator (Algorithm 1:
``loop.py`` over ``phases/``) and the evaluation it runs inside the loop. The user
commands are in ``commands/``, readings of a run's records beside the paper's in
``analysis/``."""
