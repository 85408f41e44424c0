"""TorchScript: the traced graph saved by ``torch.jit.save``, loaded by ``torch.jit.load`` with torch alone.

The signature is the extra file ``geoadapt.json`` inside the archive
(``torch.jit.load(path, _extra_files={"geoadapt.json": ""})`` fills it in). torch 2.13 calls TorchScript deprecated
(in favour of ``torch.export``) and still saves and loads it; its notices are kept off the command's stderr."""

from __future__ import annotations

import contextlib
import json
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

from geoadapt.export.format import ExportFormat

if TYPE_CHECKING:
    import torch

    from geoadapt.export.policy import Runner, Signature

#: The archive's extra file holding the signature.
SIGNATURE_FILE = "geoadapt.json"


@contextlib.contextmanager
def _no_deprecation_notices() -> Iterator[None]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        warnings.simplefilter("ignore", DeprecationWarning)
        yield


class TorchScript(ExportFormat):
    name = "torchscript"
    suffix = ".pt"
    runtime = "torch"

    def write(self, traced: torch.jit.ScriptModule, example: tuple[torch.Tensor, ...], signature: Signature,
              path: Path) -> None:
        import torch

        with _no_deprecation_notices():
            torch.jit.save(traced, str(path), _extra_files={SIGNATURE_FILE: json.dumps(signature.as_dict())})

    def runner(self, path: Path) -> Runner:
        import torch

        with _no_deprecation_notices():
            module = torch.jit.load(str(path))

        def run(obs, state):
            with torch.no_grad():
                if state is None:
                    return module(torch.as_tensor(obs)).numpy(), None
                action, after = module(torch.as_tensor(obs), torch.as_tensor(state))
                return action.numpy(), after.numpy()

        return run

    def read_signature(self, path: Path) -> dict:
        import torch

        extra = {SIGNATURE_FILE: ""}
        with _no_deprecation_notices():
            torch.jit.load(str(path), _extra_files=extra)
        return json.loads(extra[SIGNATURE_FILE])
