"""Readings of a run's records beside the paper's: Table 1 and its comparison
(:mod:`~codesharp_orchestrator.analysis.comparison`), the refinement gain
(:mod:`~codesharp_orchestrator.analysis.refinement_gain`). Pure functions over records."""
