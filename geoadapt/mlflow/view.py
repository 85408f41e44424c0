"""A sweep's saved view of MLflow's runs table: the sweep's trials as rows, its swept params and its metrics as
columns, sorted by its metric, opened by one URL in a browser that has never seen the experiment.

MLflow's UI (3.18) keeps a saved view as an experiment tag, ``mlflow.sharedViewState.<key>``
(:data:`~geoadapt.mlflow.tags.SHARED_VIEW_PREFIX`), and opens it from ``#/experiments/<id>/runs?viewStateShareKey=
<key>``. Its "Save view" button writes the tag as this envelope (the bundle's ``53787.Ho``), which is what
:func:`envelope` writes too::

    {"name": NAME, "createdAt": MS, "updatedAt": MS, "state": "deflate;" + base64(zlib(JSON of the state))}

The state is the runs page's search facets (``searchFilter``, ``orderByKey``, ``orderByAsc``, ... : the bundle's
``57637.sO``) over their defaults (``42057.G``), and its UI state (``selectedColumns``, ``columnOrder``,
``columnWidths``, ``runsHiddenMode``, ...: ``1395.HC``) over its defaults (``1395.uY``), without the keys the UI
never saves in a view (``1395.hN``: ``runsExpanded``, ``runsPinned``, ...). A URL that carries a search facet
itself makes the UI ignore the view, so the view's URL carries none.

That envelope is the UI's own format, not a public API: it is written and its URL printed only under the MLflow
versions the browser test (``tests/test_ui.py``) has seen it open in (:data:`UI_VERSIONS`); elsewhere
``geoadapt ui`` prints the filtered, sorted URL of :func:`geoadapt.commands.ui.runs_url`.
"""

from __future__ import annotations

import base64
import json
import urllib.parse
import zlib
from dataclasses import asdict, dataclass
from typing import Any

from geoadapt.mlflow.tags import PARENT_RUN_ID, SHARED_VIEW_PREFIX

#: The MLflow versions whose UI the browser test opens a view in: [low, high). 3.18's bundle is the one read here;
#: the saved-view envelope is newer than 3.15's share links, so nothing before 3.18 is claimed.
UI_VERSIONS = ((3, 18), (3, 19))
#: The UI's own limit on a saved view's tag value (it refuses to save a longer one), and the server's on any
#: experiment tag value (``mlflow.utils.validation.MAX_EXPERIMENT_TAG_VAL_LENGTH``, 20000 in 3.18).
MAX_ENVELOPE = 20000
#: The UI lists at most this many saved views of an experiment and saves no more once it holds them.
MAX_VIEWS = 40
#: The metrics a view shows beside the sweep's own, when its trials report them.
VIEW_METRICS = ("eval/success_rate", "eval/switch_rate")

_DEFLATE = "deflate;"  # the UI's compressed-text header (58180.z7)
#: The runs page's search facets with the UI's defaults (42057.G).
_FACETS = {"searchFilter": "", "orderByKey": "attributes.start_time", "orderByAsc": False, "startTime": "ALL",
           "lifecycleFilter": "Active", "datasetsFilter": [], "modelVersionFilter": "All Runs"}
#: The UI state a view saves, with the UI's defaults (1395.uY, less 1395.hN; ``compareRunCharts`` and
#: ``compareRunSections`` default to undefined, which JSON leaves out).
_UI_STATE = {"selectedColumns": ["attributes.`Source`", "attributes.`Models`", "attributes.`Dataset`"],
             "columnOrder": [], "columnWidths": {}, "runsHiddenMode": "FIRST_10_RUNS", "viewMaximized": False,
             "runListHidden": False, "isAccordionReordered": False, "useGroupedValuesInCharts": True,
             "hideEmptyCharts": True, "groupBy": None, "groupsExpanded": {},
             "globalLineChartConfig": {"xAxisKey": "step", "lineSmoothness": 0, "selectedXAxisMetricKey": ""}}


@dataclass(frozen=True)
class RunsView:
    """What a sweep's view shows: ``metrics`` and ``params`` as columns (in that order), the rows sorted by
    ``metric`` (best first for ``mode``), the run-name column wide enough for ``run_name_chars`` characters;
    ``name`` is the view's name in the UI's list of views."""

    name: str
    params: tuple[str, ...]
    metrics: tuple[str, ...]
    metric: str
    mode: str = "max"
    run_name_chars: int = 0

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> RunsView:
        return cls(doc["name"], tuple(doc["params"]), tuple(doc["metrics"]), doc["metric"], doc.get("mode", "max"),
                   int(doc.get("run_name_chars", 0)))


def column_key(kind: str, name: str) -> str:
    """The UI's key of a column (``makeCanonicalSortKey``): ``params.`seed```, ``metrics.`eval/success_rate```."""
    return f"{kind}.`{name}`"


def column_width(name: str) -> int:
    """A column width (CSS px) that shows a header of this name in full beside its sort icon."""
    return max(80, min(260, 7 * len(name) + 40))


#: The runs table's leading columns (their ag-grid ids) and their default widths: a width applies only to a column
#: the state's ``columnOrder`` lists, and the chosen columns follow these in that order.
RUN_NAME_COLUMN = column_key("attributes", "Run Name")
FIXED_COLUMNS = {"0": 73, RUN_NAME_COLUMN: 190, "runDateAndNestInfo": 150, "duration": 80}
MAX_RUN_NAME_WIDTH = 320  # past it a long name is cut: its params are columns of their own


def view_columns(view: RunsView) -> dict[str, int]:
    """The view's columns in order, with their widths: the table's leading ones, the metrics (the sort's first),
    then the params."""
    run_name = max(FIXED_COLUMNS[RUN_NAME_COLUMN], min(MAX_RUN_NAME_WIDTH, 7 * view.run_name_chars + 60))
    widths = {**FIXED_COLUMNS, RUN_NAME_COLUMN: run_name}
    widths.update({column_key("metrics", m): column_width(m) for m in view.metrics})
    widths.update({column_key("params", p): column_width(p) for p in view.params})
    return widths


def view_state(view: RunsView, parent_run_id: str) -> dict[str, Any]:
    """The state the UI restores from the view: the parent's children (flat rows), sorted by the metric; the chosen
    columns in the view's order, wide enough for their headers and the run names; every row shown in the charts."""
    widths = view_columns(view)
    facets = {**_FACETS, "searchFilter": f"tags.{PARENT_RUN_ID} = '{parent_run_id}'",
              "orderByKey": column_key("metrics", view.metric), "orderByAsc": view.mode == "min"}
    ui = {**_UI_STATE, "selectedColumns": [c for c in widths if c not in FIXED_COLUMNS], "columnOrder": list(widths),
          "columnWidths": widths, "runsHiddenMode": "SHOW_ALL"}
    return {**facets, **ui}


def envelope(view: RunsView, parent_run_id: str, created_ms: int) -> str:
    """The experiment tag's value, as the UI's "Save view" writes it (module docstring)."""
    text = json.dumps(view_state(view, parent_run_id), separators=(",", ":"))
    state = _DEFLATE + base64.b64encode(zlib.compress(text.encode())).decode("ascii")
    return json.dumps({"name": view.name, "createdAt": created_ms, "updatedAt": created_ms, "state": state},
                      separators=(",", ":"))


def read_envelope(value: str) -> tuple[str, dict[str, Any]]:
    """The name and state of a saved view's tag value, read as the UI reads it (53787.lB and _d): the envelope, its
    state compressed or plain JSON. Raises ValueError for anything else."""
    doc = json.loads(value)
    if not (isinstance(doc, dict) and isinstance(doc.get("name"), str) and isinstance(doc.get("createdAt"), int)
            and isinstance(doc.get("state"), str)):
        raise ValueError("not a saved-view envelope")
    state = doc["state"]
    if state.startswith(_DEFLATE):
        state = zlib.decompress(base64.b64decode(state[len(_DEFLATE):])).decode()
    return doc["name"], json.loads(state)


def fits(view: RunsView) -> bool:
    """The view's envelope is within the UI's and the server's limit (for any 32-character run id)."""
    return len(envelope(view, "0" * 32, 10**13)) <= MAX_ENVELOPE


def ui_supported(version: str | None) -> bool:
    """The MLflow version's UI is one the browser test opens views in (:data:`UI_VERSIONS`)."""
    from packaging.version import InvalidVersion, Version

    if not version:
        return False
    try:
        release = Version(version).release[:2]
    except InvalidVersion:
        return False
    low, high = UI_VERSIONS
    return low <= release < high


def installed_ui_supported() -> bool:
    """The installed MLflow (the one ``geoadapt ui`` serves, and the sweep writes with) is supported."""
    import mlflow

    return ui_supported(mlflow.__version__)


def view_url(base: str, experiment_id: str, key: str) -> str:
    """The URL of the saved view ``key``, as the UI's "Save view" links it (plus the ML workflow, which a new
    browser does not default to)."""
    query = urllib.parse.urlencode([("viewStateShareKey", key), ("compareRunsMode", "TABLE"),
                                    ("workflowType", "machine_learning")])
    return f"{base.rstrip('/')}/#/experiments/{experiment_id}/runs?{query}"


def views_held(tags: dict[str, str]) -> int:
    """How many saved views an experiment's tags hold."""
    return sum(1 for k in tags if k.startswith(SHARED_VIEW_PREFIX) and len(k) > len(SHARED_VIEW_PREFIX))
