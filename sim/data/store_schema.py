"""The columns of a store's Parquet files, and the description every file carries of them, so
that a reader of the files alone (pandas, duckdb, polars, pyarrow) knows each column's unit and
meaning and the names of its integer codes, without this package.

A file describes itself in three places, all written from `COLUMNS`:
- each Arrow field's metadata: `unit`, `description` and, for a coded column, `labels` (JSON
  {code: name}), read by `pyarrow.parquet.read_schema(file).field(name).metadata`;
- the file's key-value metadata `spiced.columns`: JSON {column: {unit, description, labels?}}
  (duckdb: `parquet_kv_metadata(file)`; polars: `polars.read_parquet_metadata(file)`), and
  `spiced.format_version`;
- `PANDAS_ATTRS`, pandas' own key, so `pandas.read_parquet(STORE).attrs["columns"]` holds the
  same description.

The `split` column repeats the split of the file a row is in (`train`, `val`, `test`), so a
reader of the whole folder (`pandas.read_parquet(STORE)`) can tell the splits apart; it is
derived from the manifest's split assignment, so the content digest leaves it out.
"""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa

from sim.data.scenario import (
    AgentType,
    LaneSubtype,
    RoadEdgeSubtype,
    RoadLineSubtype,
    RoadType,
    SignalState,
)

# Per-agent-step arrays stored flattened row-major [A * T].
TRACK_FIELDS = {
    "x": np.float32, "y": np.float32, "z": np.float32, "heading": np.float32,
    "vx": np.float32, "vy": np.float32, "valid": np.bool_,
}
# Other arrays, stored flattened; their trailing shape is rebuilt on read.
ARRAY_FIELDS = {
    "length": np.float32, "width": np.float32, "height": np.float32,
    "agent_type": np.int8, "agent_id": np.int64, "goal": np.float32,
    "tracks_to_predict": np.int32, "objects_of_interest": np.int32,
    "road_points": np.float32, "road_offsets": np.int32, "road_type": np.int8,
    "road_subtype": np.int8, "road_id": np.int64,
    "tl_lane_id": np.int64, "tl_state": np.int8, "tl_stop_point": np.float32,
}
SCALAR_FIELDS = {
    "scenario_id": pa.string(), "source": pa.string(), "num_agents": pa.int32(),
    "num_steps": pa.int32(), "sdc_index": pa.int32(), "current_time_index": pa.int32(),
    "dt_s": pa.float64(), "sdc_source": pa.string(),
}
# Columns that repeat what the manifest says (the digest leaves them out; readers ignore them).
DERIVED_FIELDS = {"split": pa.string()}

_AT = "flattened row-major [num_agents * num_steps]"


def _labels(*enums) -> dict[str, str]:
    return {str(int(member)): member.name.lower() for enum in enums for member in enum}


# column -> (unit, meaning); "" where a unit does not apply.
COLUMNS: dict[str, tuple[str, str]] = {
    "scenario_id": ("", "the source's scene id (unique in the store)"),
    "source": ("", "where the scene came from (womd, gpudrive-json, generator, ...)"),
    "num_agents": ("count", "agents A in the scene"),
    "num_steps": ("count", "logged steps T (91 for WOMD)"),
    "sdc_index": ("index", "the self-driving car's agent index, -1 if none"),
    "current_time_index": ("index", "the step that is 'now' in the log (10 for WOMD)"),
    "dt_s": ("s", "time between steps"),
    "sdc_source": ("", "logged: the source flags the SDC; stand-in: chosen at import; none"),
    "x": ("m", f"agent centre x, world frame, {_AT}"),
    "y": ("m", f"agent centre y, world frame, {_AT}"),
    "z": ("m", f"agent centre z, world frame, {_AT}"),
    "heading": ("rad", f"yaw counter-clockwise from +x, in [-pi, pi], {_AT}"),
    "vx": ("m/s", f"velocity x, world frame, {_AT}"),
    "vy": ("m/s", f"velocity y, world frame, {_AT}"),
    "valid": ("", f"whether the agent's state was observed at the step, {_AT}"),
    "length": ("m", "box length along the heading, per agent"),
    "width": ("m", "box width, per agent"),
    "height": ("m", "box height, per agent"),
    "agent_type": ("code", "agent type per agent (labels)"),
    "agent_id": ("", "the source's track id per agent"),
    "goal": ("m", "goal position per agent, flattened [num_agents * 2] (x, y)"),
    "tracks_to_predict": ("index", "agent indices the source asks to predict"),
    "objects_of_interest": ("index", "agent indices the source marks as interesting"),
    "road_points": ("m", "road polyline points, flattened [P * 3] (x, y, z)"),
    "road_offsets": ("index", "polyline r is road_points[offsets[r]:offsets[r+1]], [R + 1]"),
    "road_type": ("code", "polyline type per polyline (labels)"),
    "road_subtype": ("code", "WOMD sub-type of the polyline's type (labels per road type)"),
    "road_id": ("", "the source's map feature id per polyline"),
    "tl_lane_id": ("", "map feature id of each traffic-light-controlled lane [L]"),
    "tl_state": ("code", "signal state per controlled lane and step, flattened [L * T] "
                         "(labels)"),
    "tl_stop_point": ("m", "stop point per controlled lane, flattened [L * 3] (x, y, z)"),
    "split": ("", "the split of the file the row is in: train, val or test"),
}
LABELS: dict[str, dict] = {
    "agent_type": _labels(AgentType),
    "road_type": _labels(RoadType),
    "road_subtype": {"lane": _labels(LaneSubtype), "road_line": _labels(RoadLineSubtype),
                     "road_edge": _labels(RoadEdgeSubtype)},
    "tl_state": _labels(SignalState),
}


def describe_column(name: str) -> dict:
    """{unit, description[, labels]} of a column: what the files' metadata say of it."""
    unit, meaning = COLUMNS[name]
    return {"unit": unit, "description": meaning} | (
        {"labels": LABELS[name]} if name in LABELS else {})


def _field(name: str, kind: pa.DataType) -> pa.Field:
    described = describe_column(name)
    metadata = {k: v if isinstance(v, str) else json.dumps(v) for k, v in described.items()}
    return pa.field(name, kind, metadata=metadata)


def store_schema(format_version: int) -> pa.Schema:
    """The Arrow schema of a store's Parquet files, with the description of every column."""
    kinds = {**SCALAR_FIELDS,
             **{k: pa.list_(pa.from_numpy_dtype(np.dtype(v)))
                for k, v in {**TRACK_FIELDS, **ARRAY_FIELDS}.items()},
             **DERIVED_FIELDS}
    columns = {name: describe_column(name) for name in kinds}
    metadata = {"spiced.columns": json.dumps(columns),
                "spiced.format_version": str(format_version),
                "PANDAS_ATTRS": json.dumps({"format_version": format_version,
                                            "columns": columns})}
    return pa.schema([_field(k, v) for k, v in kinds.items()], metadata=metadata)
