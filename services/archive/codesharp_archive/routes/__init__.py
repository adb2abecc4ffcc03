"""REST routes of the archive service, grouped by resource."""
