"""``geoadapt export SOURCE --format FORMAT --out FILE``: a trained adapter's executed policy as a plain file that its
format's runtime loads alone (:mod:`geoadapt.export`). SOURCE is a trial's artifacts directory, an MLflow run id or
``models:/NAME@ALIAS`` (``models:/NAME/VERSION``). Prints what was written, with the file's signature, as JSON."""

from __future__ import annotations

import argparse
import json

from geoadapt.commands._args import quiet_mlflow, writable_file


def _formats() -> list[str]:
    from geoadapt.export import FORMATS  # light: the formats import their runtimes only when they write or run

    return list(FORMATS)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("source", metavar="SOURCE",
                   help="a trial's artifacts directory, an MLflow run id, or models:/NAME@ALIAS (models:/NAME/VERSION)")
    p.add_argument("--format", required=True, choices=_formats(), help="the file's format")
    p.add_argument("--out", required=True, type=writable_file, metavar="FILE",
                   help="the file to write (replaced only once the new one acts as the adapter does)")
    p.add_argument("--tracking-uri", default=None, metavar="URI", help="MLflow tracking URI of a run id or models:/")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")


def run(args: argparse.Namespace) -> int:
    quiet_mlflow()  # a run id's or a model's download
    import torch

    from geoadapt.export import export_adapter, get_format
    from geoadapt.loading import load_adapter

    torch.set_num_threads(1)
    get_format(args.format)  # a missing extra is refused before anything is loaded
    done = export_adapter(load_adapter(args.source, args.tracking_uri), args.format, args.out)
    print(json.dumps(done) if args.json else json.dumps(done, indent=2))
    return 0
