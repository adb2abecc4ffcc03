"""The SHARP core (paper §2.1-2.2, §2.5): skill programs in the paper's template, the
Craftax condition helpers, the seed archive and skill library, the archive compiler and
its kernels, and the batched training environment. Needs the ``sharp`` extra (JAX,
Craftax)."""
