"""Tracking: the sweep's directory (:mod:`.directory`), its MLflow run layout and trial -> run journal
(:mod:`.mlflow_runs` on :mod:`.tracker_core`, the store's URI in :mod:`.stores`), the params a trial run records
(:mod:`.params`), the trial report that carries results from the trainable to the driver (:mod:`.report`), the
driver-side Tune callback that writes MLflow from its own thread (:mod:`.worker`) and shows progress
(:mod:`.callback`) and provenance (:mod:`.provenance`). MLflow is imported by ``mlflow_runs`` and ``tracker_core``
alone and Ray by ``callback`` alone; the rest is read by commands that start neither (``sweep diff``,
``sweep best``)."""
