"""The adapted policy as a plain file: ``geoadapt export SOURCE --format FORMAT --out FILE``.

The file maps a batch of observations to the action the env executes, what ``load_adapter(SOURCE).act(obs)``
returns: deterministic, the frozen bases' normalisation inside, NaN as 0, clipped to the task's action box. It loads
with its format's runtime alone (no geoadapt). The signature, for every format (``n`` any batch size)::

    obs     float32 [n, obs_dim]                 ->  action       float32 [n, act_dim]

and for a class that keeps a state from step to step (:attr:`geoadapt.adapters.Adapter.state_name`; hard switching's
``member``, the base each row acts with), the state is an explicit input and output, as torchrl's
``export_onnx_policy`` takes a recurrent state::

    obs     float32 [n, obs_dim],                ->  action       float32 [n, act_dim],
    member  int64   [n] (-1: episode start)          next_member  int64   [n]   (feed it back next step)

Each file embeds this signature as JSON (:class:`~geoadapt.export.policy.Signature`: names, dtypes, shapes, the
action box, the state's initial value and meaning, the target class, task and source).

:func:`export_adapter` traces the policy once (:mod:`geoadapt.export.policy`), writes the file to a temporary sibling
of ``out``, loads it back with the format's runtime and compares it with ``act`` on probe observations (several
batch sizes and steps, actions on the box's bounds among them); only a file within
``TOLERANCE`` (1e-5) is renamed onto ``out``. Otherwise nothing is written there and the error
says why in one line.

:data:`FORMATS` is the only list of the formats' names; each lives in its own module.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from geoadapt.errors import UsageError
from geoadapt.export.format import ExportFormat
from geoadapt.export.onnx import Onnx
from geoadapt.export.torchscript import TorchScript
from geoadapt.files import temporary_path

#: format name -> format: the only list of the names
FORMATS: dict[str, ExportFormat] = {f.name: f for f in (TorchScript(), Onnx())}


class ExportError(UsageError):
    """An export that cannot be made or does not act as the adapter does; nothing was written at ``out``."""


def get_format(name: str) -> ExportFormat:
    """The format ``name``, its packages importable: an unknown name or a missing extra is an :class:`ExportError`."""
    if name not in FORMATS:
        raise ExportError(f"--format: unknown format {name!r}; known: {', '.join(FORMATS)}")
    fmt = FORMATS[name]
    missing = fmt.missing()
    if missing:
        hint = f" (pip install 'geoadapt[{fmt.extra}]')" if fmt.extra else ""
        raise ExportError(f"--format {name}: needs {', '.join(missing)}, which this Python cannot import{hint}")
    return fmt


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return f"{type(exc).__name__}: {text.splitlines()[0]}" if text else type(exc).__name__


def _warned(notes: list[str]) -> str:
    """What the tracer warned first (a trace that may not hold for other inputs says so), for a refusal."""
    return f"; the tracer warned: {notes[0]}" if notes else ""


def export_adapter(loaded: Any, format: str, out: str | Path) -> dict[str, Any]:
    """Write the executed policy of ``loaded`` (a :class:`~geoadapt.loading.LoadedAdapter`) to ``out`` in
    ``format`` (module docstring); returns what was written: the path, its size, the signature and the largest
    difference from ``act`` on the probes."""
    from geoadapt.export.policy import TOLERANCE, signature_of, trace_policy, verify  # torch: once a file is made

    fmt = get_format(format)
    out = Path(out)
    signature = signature_of(loaded)
    tmp = temporary_path(out, fmt.suffix)
    notes: list[str] = []
    try:
        try:
            traced, example, notes = trace_policy(loaded)
            fmt.write(traced, example, signature, tmp)
            error = verify(fmt.runner(tmp), loaded, signature)
        except Exception as exc:  # noqa: BLE001 (the tracer's, exporter's or runtime's refusal: one line, nothing at out)
            raise ExportError(f"{out}: not written: {format} cannot hold this {loaded.config.target_class} policy "
                              f"({_first_line(exc)}){_warned(notes)}") from None
        if not error <= TOLERANCE:
            raise ExportError(f"{out}: not written: the {format} file's actions differ from act by {error:.3g} "
                              f"(> {TOLERANCE:g}) on probe observations{_warned(notes)}")
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return {"out": str(out), "format": format, "bytes": out.stat().st_size, "max_abs_error": error,
            "runtime": fmt.runtime, "signature": signature.as_dict()}


__all__ = ["FORMATS", "ExportError", "ExportFormat", "export_adapter", "get_format"]
