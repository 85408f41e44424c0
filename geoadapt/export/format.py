"""What a file format of :mod:`geoadapt.export` provides: a name, the packages it needs, a writer and a runner.

A format module imports torch and its runtime inside its methods: the command line lists :data:`geoadapt.export.FORMATS`
while it builds its parser, before any command runs."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import TYPE_CHECKING, ClassVar

if TYPE_CHECKING:  # the CLI lists the formats while it parses: nothing here imports torch until a file is made
    import torch

    from geoadapt.export.policy import Runner, Signature


class ExportFormat:
    """One format of an exported policy. A new format is one module with a subclass and a line in
    :data:`geoadapt.export.FORMATS`."""

    #: the name ``--format`` takes
    name: ClassVar[str] = ""
    #: the file name suffix it is known by (the docs' examples; ``--out`` takes any name)
    suffix: ClassVar[str] = ""
    #: the modules it needs beyond torch, and the extra of geoadapt that installs them
    requires: ClassVar[tuple[str, ...]] = ()
    extra: ClassVar[str | None] = None
    #: the one package a consumer needs to load and run the file
    runtime: ClassVar[str] = ""

    def missing(self) -> list[str]:
        """The modules of :attr:`requires` that this Python cannot import."""
        return [m for m in self.requires if importlib.util.find_spec(m) is None]

    def write(self, traced: torch.jit.ScriptModule, example: tuple[torch.Tensor, ...], signature: Signature,
              path: Path) -> None:
        """Write the traced executed policy (traced on ``example``) to ``path``, ``signature`` embedded as JSON."""
        raise NotImplementedError

    def runner(self, path: Path) -> Runner:
        """The file at ``path`` loaded with this format's runtime, as a function of NumPy arrays (one thread)."""
        raise NotImplementedError

    def read_signature(self, path: Path) -> dict:
        """The signature embedded in the file at ``path``."""
        raise NotImplementedError
