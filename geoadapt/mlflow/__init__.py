"""The one MLflow seam outside the sweep service: what turns a trial's plain files into MLflow's own things, and
reads them back. The core (``run_trial``, ``geoadapt adapt``, :func:`geoadapt.load_adapter` on a directory) never
imports it.

* :mod:`.model`: a trial's adapter as an MLflow pyfunc model (a LoggedModel on the trial's run), its demo set as an
  MLflow dataset;
* :mod:`.model_code`: the model's code, which MLflow runs when the model is loaded;
* :mod:`.runs`: a trial's files from its MLflow run (what ``load_adapter(RUN_ID)`` reads), and the client other
  commands read a store with.
"""
