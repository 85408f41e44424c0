"""Tracking: the sweep's directory (:mod:`.directory`), its MLflow run layout and trial -> run journal
(:mod:`.mlflow_runs`), the trial report that carries results from the trainable to the driver (:mod:`.report`),
the driver-side Tune callback that writes MLflow (:mod:`.callback`) and provenance (:mod:`.provenance`). Only
``callback`` imports Ray, and MLflow is imported where a run is written."""
