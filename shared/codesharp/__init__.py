"""codesharp: CODE-SHARP, continuous open-ended discovery and evolution of skills as
hierarchical reward programs (SHARPs).

This package is the library every service imports: shared schemas, content hashing,
pseudo-code rendering and the typed HTTP clients. Services live in their own packages
(``codesharp_archive``, ...), fronted by the single ``codesharp`` console script.
"""

__version__ = "0.1.0"
