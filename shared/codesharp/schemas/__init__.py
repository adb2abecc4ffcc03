"""Schemas shared between services and their clients."""
