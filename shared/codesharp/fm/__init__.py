"""The foundation-model layer: client, roles, prompts, parsers and the offline backend."""
