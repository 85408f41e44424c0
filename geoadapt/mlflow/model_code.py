"""The code of a trained adapter's MLflow model (:mod:`geoadapt.mlflow.model`). MLflow runs this file when the model
is loaded (models from code) instead of unpickling an object; the package never imports it."""

from pathlib import Path

import mlflow
import numpy as np
from mlflow.pyfunc import PythonModel


class AdapterModel(PythonModel):
    """A trained adapter over its frozen base policies, acting deterministically: observations ``(n, obs_dim)``
    (float32 or float64 arrays, or a DataFrame of ``obs_dim`` columns) to the actions the env executes, ``(n,
    act_dim)`` float32, inside the task's action box. ``params={"raw": True}``: the policy's raw means instead
    (before the box). ``params={"reset": [True]}`` starts every row's episode afresh before acting (a hard switch
    forgets its current base), ``params={"reset": mask}`` (one bool per row) only the rows marked."""

    _skip_type_hint_validation = True  # the model's signature is explicit; predict takes arrays, not type hints

    def load_context(self, context):
        from geoadapt.loading import load_adapter_files

        art = context.artifacts
        self.loaded = load_adapter_files(Path(art["config"]), Path(art["adapter"]), store=Path(art["bases"]))

    def predict(self, context, model_input, params=None):
        obs = model_input.to_numpy() if hasattr(model_input, "to_numpy") else model_input
        obs = np.ascontiguousarray(np.atleast_2d(np.asarray(obs, dtype=np.float32)))  # C order: the same sums
        params = params or {}
        reset = np.atleast_1d(np.asarray(params.get("reset", False), dtype=bool))
        if reset.any() and hasattr(self.loaded.adapter, "reset"):
            self.loaded.adapter.reset(np.broadcast_to(reset, (len(obs),)).copy())
        return self.loaded.act(obs, raw=bool(params.get("raw", False))).astype(np.float32)


mlflow.models.set_model(AdapterModel())
