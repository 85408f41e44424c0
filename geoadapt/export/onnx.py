"""ONNX: the traced graph converted by torch's TorchScript-based ONNX exporter, run by onnxruntime alone.

**Which exporter, and why.** torch 2.13's ``torch.onnx.export`` defaults to ``dynamo=True``, which needs
``onnxscript`` (not installed here, nor in the ``export`` extra) and goes through ``torch.export`` on the eager module;
``dynamo=False`` takes the TorchScript-based exporter (deprecated upstream but shipped and working in 2.13), which
converts the very graph that the ``torchscript`` format saves, so both files come from one trace. Opset
:data:`OPSET` (onnxruntime 1.13 and later run it) has every operator the policies use (MatMul, Gemm, Tanh, Max/Min,
ArgMax, GatherElements, ScatterElements, Where, IsNaN). The batch axis is dynamic on every input and output.

The signature is the model's metadata property ``geoadapt`` (JSON): ``onnx.load(path).metadata_props``, or
``onnxruntime.InferenceSession(path).get_modelmeta().custom_metadata_map["geoadapt"]``."""

from __future__ import annotations

import contextlib
import io
import json
import os
import sys
import tempfile
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

from geoadapt.export.format import ExportFormat

if TYPE_CHECKING:
    import torch

    from geoadapt.export.policy import Runner, Signature

#: The ONNX opset the files are written with.
OPSET = 17
#: The metadata property holding the signature.
SIGNATURE_KEY = "geoadapt"


@contextlib.contextmanager
def _stderr_dropped() -> Iterator[None]:
    """File descriptor 2 sent nowhere: on a graph it cannot convert, torch 2.13's TorchScript-based exporter writes the
    whole graph to C++'s stderr (its logging is on whatever ``verbose`` says: ``setup_onnx_logging`` tests the
    function ``_jit_is_onnx_log_enabled`` rather than its value); the error itself is raised and reported in one
    line."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with tempfile.TemporaryFile() as sink:
            os.dup2(sink.fileno(), 2)
            try:
                yield
            finally:
                os.dup2(saved, 2)
    finally:
        os.close(saved)


class Onnx(ExportFormat):
    name = "onnx"
    suffix = ".onnx"
    requires = ("onnx", "onnxruntime")
    extra = "export"
    runtime = "onnxruntime"

    def write(self, traced: torch.jit.ScriptModule, example: tuple[torch.Tensor, ...], signature: Signature,
              path: Path) -> None:
        import onnx
        import torch

        names = signature.input_names + signature.output_names
        buffer = io.BytesIO()
        with warnings.catch_warnings(), _stderr_dropped():
            warnings.simplefilter("ignore")  # the exporter's deprecation notices: this one is chosen (docstring)
            torch.onnx.export(traced, example, buffer, dynamo=False, input_names=signature.input_names,
                              output_names=signature.output_names, dynamic_axes={n: {0: "batch"} for n in names},
                              opset_version=OPSET)
        model = onnx.load_from_string(buffer.getvalue())
        model.doc_string = "geoadapt executed policy: " + ", ".join(signature.input_names) + " -> " + ", ".join(
            signature.output_names)
        entry = model.metadata_props.add()
        entry.key, entry.value = SIGNATURE_KEY, json.dumps(signature.as_dict())
        onnx.checker.check_model(model)
        path.write_bytes(model.SerializeToString())

    def _session(self, path: Path):
        import onnxruntime

        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = options.inter_op_num_threads = 1
        options.log_severity_level = 4  # fatal only: a run's error is raised, and stderr belongs to the command
        return onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])

    def runner(self, path: Path) -> Runner:
        import numpy as np

        session = self._session(path)
        names = [i.name for i in session.get_inputs()]

        def run(obs, state):
            feeds = {names[0]: np.ascontiguousarray(obs, dtype=np.float32)}
            if state is not None:
                feeds[names[1]] = np.ascontiguousarray(state)
            out = session.run(None, feeds)
            return out[0], (out[1] if state is not None else None)

        return run

    def read_signature(self, path: Path) -> dict:
        return json.loads(self._session(path).get_modelmeta().custom_metadata_map[SIGNATURE_KEY])
