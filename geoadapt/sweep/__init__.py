"""The sweep service: a YAML spec -> Ray Tune (Optuna where asked) -> one MLflow run per trial.

Ray lives only in this package (``actors``, ``trainable``, ``callback``, ``runner``); MLflow only in
:mod:`geoadapt.tracking`. ``spec`` and ``space`` import neither, so a spec is validated (and a dry run printed)
before Ray or MLflow are imported.
"""
