"""The archive service: the SQL-backed skill archive of a run, served over FastAPI.

Only this package opens the database; everything else uses its REST API through
``codesharp.clients.archive``."""
