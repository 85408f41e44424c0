"""Tracking: the sweep's directory (:mod:`.directory`), its MLflow run layout and trial -> run journal
(:mod:`.mlflow_runs`), the trial report that carries results from the trainable to the driver (:mod:`.report`),
the driver-side Tune callback that writes MLflow and shows progress (:mod:`.callback`) and provenance
(:mod:`.provenance`). MLflow is imported by ``mlflow_runs`` alone and Ray by ``callback`` alone; the rest is
read by commands that start neither (``sweep diff``, ``sweep best``)."""
