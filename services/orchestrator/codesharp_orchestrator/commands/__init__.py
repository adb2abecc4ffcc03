"""The user commands: ``codesharp run``, ``eval``, ``baseline``, ``ablate`` and ``report``.

Each command module imports the loop service (:mod:`codesharp_orchestrator`) and shared
modules, never another command; what commands share is the run directory
(:mod:`~codesharp_orchestrator.commands.rundir`) and the baseline agents a run directory can
hold (:mod:`~codesharp_orchestrator.commands.agents`).
"""
