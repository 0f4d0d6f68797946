"""A trained policy as a deployable ``torch.export`` program (normaliser included; plain ``torch`` loads
it): :mod:`dm1.deploy.export`, ``dm1-export`` / ``python -m dm1.deploy``. See ``docs/deploy.md``."""

from dm1.deploy.export import (
    IO_ENTRY,
    DeployablePolicy,
    compile_program,
    example_inputs,
    export_policy,
    max_export_error,
    read_io,
    save_program,
)

__all__ = [
    "IO_ENTRY",
    "DeployablePolicy",
    "compile_program",
    "example_inputs",
    "export_policy",
    "max_export_error",
    "read_io",
    "save_program",
]
