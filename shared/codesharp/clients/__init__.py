"""HTTP clients of the codesharp services."""
