"""Sandboxed skill-compilation workers: FM-written skill code checked in isolation."""
