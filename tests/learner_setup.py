"""A tiny archive and network for the learner tests."""

import functools

from codesharp.config import NetworkConfig

TINY = NetworkConfig(num_layers=1, num_heads=2, d_model=32, qkv_dim=32, mlp_dim=32, memory=8)


@functools.cache
def wood_program():
    """FindTree and MineWood (MineWood's one condition hands over to FindTree)."""
    from codesharp.sharp.compiler import compile_archive
    from codesharp.sharp.library import library_by_name, library_sources
    from codesharp.sharp.skill import LoadedSkill, load_trusted_skill
    from sharp_states import reset_state

    specs = [library_by_name()[n] for n in ("FindTree", "MineWood")]
    skills = [LoadedSkill(i, s.name, load_trusted_skill(c)) for i, s, c in library_sources(specs)]
    return compile_archive(skills, reset_state(0))
