"""One HDF5 file per run: the recorded signals plus the run's metadata.

Layout (``SCHEMA_VERSION`` 2; a file of one joint is written as 1, and one that named no rig reads
in softarm from before rigs as it always did)::

    /                     attrs: schema_version (int), meta_json (RunMeta as JSON)
    /signals/<name>       float64 1-D datasets, equally long, attr ``unit`` parsed from the name:
                          the run's joint (meta.joint: the one its plan targeted)
    /joints/<joint>/<name>  a rig's other joints' signals, the same channels (schema 2)

A rig run's metadata names its rig (``rig``: the description it ran) and its joint; ``read_joints``
gives every joint's signals in the rig's order; CSV prefixes each column with its joint.

Files are written atomically (temporary file in the same directory, fsync, ``os.replace``), so a
crash never leaves a half-written file under the final name. ``update_meta`` rewrites only the
``meta_json`` attribute in place (small, but not atomic). Opening waits briefly for HDF5's file
lock when another process holds the file.
"""

from __future__ import annotations

import logging
import os
import re
import secrets
import tempfile
import time
from collections.abc import Callable, Iterator, Mapping
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field, field_validator

if TYPE_CHECKING:  # h5py (0.09 s) is imported by what reads or writes a file, not by every importer
    import h5py

logger = logging.getLogger(__name__)

SCHEMA_VERSION = 2
"""Version of the file layout; readers refuse files newer than this. 2: a rig's other joints (/joints)."""
ONE_JOINT_SCHEMA = 1
"""The version a file of one joint is written with: its layout is version 1's, which older readers read."""

RunStatus = Literal["running", "completed", "aborted", "failed"]

RUN_ID_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$"
"""Run ids are file names (``runs/<run_id>.h5``): no separators, no leading dot."""

CHANNEL_NAME_PATTERN = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")

# Unit suffixes of channel names, matched longest first ("velocity_rad_s" is rad/s, not s).
_UNIT_SUFFIXES: dict[str, str] = {
    "rad_s2": "rad/s^2",
    "rad_s": "rad/s",
    "deg_s": "deg/s",
    "kgcm2": "kg/cm^2",
    "kgm2": "kg*m^2",
    "nm_s": "N*m*s",
    "nm": "N*m",
    "rad": "rad",
    "deg": "deg",
    "hz": "Hz",
    "pct": "%",
    "ma": "mA",
    "mm": "mm",
    "s": "s",
    "n": "N",
    "m": "m",
    "v": "V",
}
_SUFFIXES_LONGEST_FIRST = sorted(_UNIT_SUFFIXES, key=len, reverse=True)

_OPEN_TIMEOUT_S = 2.0
_T = TypeVar("_T")


def current_software_version() -> str:
    """The installed softarm version, or "unknown" when running from an uninstalled tree."""
    try:
        return metadata.version("softarm")
    except metadata.PackageNotFoundError:
        return "unknown"


def utc_now_iso() -> str:
    """The current UTC time in the normalised form RunMeta stores (sortable as text)."""
    return _format_utc(datetime.now(UTC))


def _format_utc(dt: datetime) -> str:
    return dt.astimezone(UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


class RunGap(BaseModel):
    """Samples a run is missing, and where: its recorder was down longer than the ring holds.

    A run file never hides a gap: its t_s jumps there, and its metadata lists each one.
    """

    model_config = ConfigDict(extra="forbid")

    start_index: int = Field(ge=0, description="Ring index of the first missing sample.")
    t_s: float = Field(ge=0.0, description="Run time of the first missing sample, s.")
    samples: int = Field(gt=0, description="Consecutive samples missing (at sample_rate_hz).")


class RunMeta(BaseModel):
    """Everything needed to interpret and reproduce one run; stored in the file and the catalog.

    ``started_utc`` accepts any timezone-aware ISO 8601 string and is normalised to
    ``YYYY-MM-DDTHH:MM:SS.ffffffZ`` so that text order is time order. Dict fields must hold
    JSON-serializable values (plain floats, not numpy arrays).
    """

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    run_id: str = Field(pattern=RUN_ID_PATTERN)
    plan: dict[str, Any] = Field(default_factory=dict)
    plan_kind: str
    controller: str
    gains: dict[str, Any] = Field(default_factory=dict)
    plant: dict[str, Any] = Field(default_factory=dict)
    model: dict[str, Any] = Field(default_factory=dict)
    calibration: str | None = Field(None, description="The calibration profile the run's model came from.")
    seed: int | None = None
    software_version: str = Field(default_factory=current_software_version)
    started_utc: str
    duration_s: float = Field(ge=0.0)
    status: RunStatus = "running"
    metrics: dict[str, Any] = Field(default_factory=dict)
    commands: list[dict[str, Any]] = Field(default_factory=list)
    sample_rate_hz: float = Field(gt=0.0)
    sweep_id: str | None = Field(None, description="The sweep this run is a point of (no signals kept).")
    gaps: list[RunGap] = Field(default_factory=list, description="Spans of samples the recorder could not read.")
    campaign_id: str | None = Field(None, description="The campaign whose queue ran it.")
    campaign_item: int | None = Field(None, ge=0, description="Its item in the campaign (from 0).")
    rig: dict[str, Any] | None = Field(None, description="The rig it ran on, as its description (null: none "
                                                         "was named, the one-joint testbed).")  # fmt: skip
    joint: str | None = Field(None, description="The rig's joint the run's signals are (the plan's target).")

    def to_json(self) -> str:
        """As the file stores it: a run that named no rig without the rig's fields, so that readers
        from before rigs (which refuse fields they do not know) read it as they always did."""
        return self.model_dump_json(exclude={k for k in ("rig", "joint") if getattr(self, k) is None})

    @field_validator("started_utc")
    @classmethod
    def _normalise_utc(cls, v: str) -> str:
        try:
            dt = datetime.fromisoformat(v)
        except ValueError as exc:
            raise ValueError(f"started_utc is not ISO 8601: {v!r}") from exc
        if dt.tzinfo is None:
            raise ValueError(f"started_utc must carry a timezone (e.g. 'Z'): {v!r}")
        return _format_utc(dt)


def new_run_id(now: datetime | None = None) -> str:
    """A new run id ``YYYYmmddTHHMMSSZ-xxxxxxxx`` (UTC, 8 random hex digits), sortable by time.

    32 random bits: a thousand runs in one second collide with odds of 1 in 8600 (24 bits gave 3 %).
    """
    dt = (now or datetime.now(UTC)).astimezone(UTC)
    return f"{dt.strftime('%Y%m%dT%H%M%SZ')}-{secrets.token_hex(4)}"


def unit_from_name(name: str) -> str:
    """The unit a channel name declares by its suffix (``angle_rad`` → ``rad``); "" if none."""
    lower = name.lower()
    for suffix in _SUFFIXES_LONGEST_FIRST:
        if lower.endswith("_" + suffix):
            return _UNIT_SUFFIXES[suffix]
    return ""


def _validate_channels(channels: Mapping[str, ArrayLike]) -> dict[str, NDArray[np.float64]]:
    """Channels as contiguous float64 arrays; raises naming the first offending channel."""
    if "t_s" not in channels:
        raise ValueError(f"channels must include 't_s', got {sorted(channels)}")
    out: dict[str, NDArray[np.float64]] = {}
    n_ref: int | None = None
    for name, data in channels.items():
        if not isinstance(name, str) or not CHANNEL_NAME_PATTERN.match(name):
            raise ValueError(f"channel name {name!r} must be an identifier like 'angle_rad'")
        arr = np.asarray(data)
        if np.iscomplexobj(arr) or not (np.issubdtype(arr.dtype, np.number) or arr.dtype == bool):
            raise TypeError(f"channel {name!r} must be real numeric, got dtype {arr.dtype}")
        if arr.ndim != 1:
            raise ValueError(f"channel {name!r} must be 1-D, got shape {arr.shape}")
        if n_ref is None:
            n_ref = arr.size
        elif arr.size != n_ref:
            first = next(iter(out))
            raise ValueError(f"channel {name!r} has {arr.size} samples, {first!r} has {n_ref}")
        out[name] = np.ascontiguousarray(arr, dtype=np.float64)
    # t_s first, then the caller's order.
    return {"t_s": out["t_s"], **{k: v for k, v in out.items() if k != "t_s"}}


def _fsync_path(path: Path, *, directory: bool = False) -> None:
    """Flush a file's (or a directory entry's) data to disk."""
    flags = os.O_RDONLY | (getattr(os, "O_DIRECTORY", 0) if directory else 0)
    fd = os.open(path, flags)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _atomic_write(path: Path, write: Callable[[Path], None]) -> Path:
    """Write via ``write(tmp_path)`` to a temporary sibling, fsync, then rename onto ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        write(tmp)
        _fsync_path(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    try:
        _fsync_path(path.parent, directory=True)
    except OSError:  # some filesystems refuse directory fsync; the rename itself is done
        logger.debug("directory fsync not supported for %s", path.parent)
    return path


def atomic_write_text(path: Path, text: str) -> Path:
    """A text file written whole or not at all (temporary sibling, fsync, rename)."""

    def write(tmp: Path) -> None:
        tmp.write_text(text, encoding="utf-8")

    return _atomic_write(path, write)


def _with_h5(path: str | os.PathLike[str], mode: str, fn: Callable[[h5py.File], _T]) -> _T:
    """Run ``fn`` on the open file, retrying for a while if another process holds the lock."""
    import h5py

    deadline = time.monotonic() + _OPEN_TIMEOUT_S
    while True:
        try:
            f = h5py.File(path, mode)
        except BlockingIOError:
            if time.monotonic() >= deadline:
                raise
            time.sleep(0.01)
            continue
        with f:
            return fn(f)


def _meta_from_file(f: h5py.File) -> RunMeta:
    version = f.attrs.get("schema_version")
    raw = f.attrs.get("meta_json")
    if version is None or raw is None:
        raise ValueError(f"{f.filename} is not a softarm run file (no schema_version/meta_json)")
    if int(version) > SCHEMA_VERSION:
        raise ValueError(f"{f.filename} has schema_version {int(version)} > supported {SCHEMA_VERSION}")
    text = raw.decode() if isinstance(raw, bytes) else str(raw)
    return RunMeta.model_validate_json(text)


def write_run(
    path: str | os.PathLike[str],
    meta: RunMeta,
    channels: Mapping[str, ArrayLike],
    others: Mapping[str, Mapping[str, ArrayLike]] | None = None,
) -> Path:
    """Write a complete run file atomically and return its path.

    Args:
        path: Target file; its directory is created if needed. An existing file is replaced.
        meta: The run's metadata.
        channels: Equally long 1-D real arrays keyed by names with unit suffixes; must include
            ``t_s``. Stored as float64 in the given order (``t_s`` first). A rig's run: its joint's.
        others: A rig's other joints' channels by joint name (as long as `channels`).

    Raises:
        ValueError, TypeError: On a missing ``t_s``, a bad name, shape, dtype or length; the
            message names the channel.
    """
    arrays = _validate_channels(channels)
    n = next(iter(arrays.values())).size
    joints = {}
    for joint, chans in (others or {}).items():
        if not CHANNEL_NAME_PATTERN.match(joint) or joint == meta.joint:
            raise ValueError(f"others: {joint!r} is no other joint's name")
        joints[joint] = _validate_channels(chans)
        if next(iter(joints[joint].values())).size != n:
            raise ValueError(f"others.{joint}: {next(iter(joints[joint].values())).size} samples, the run has {n}")
    meta_json = meta.to_json()

    def write(tmp: Path) -> None:
        import h5py

        with h5py.File(tmp, "w", track_order=True) as f:
            f.attrs["schema_version"] = SCHEMA_VERSION if joints else ONE_JOINT_SCHEMA
            f.attrs["meta_json"] = meta_json
            _write_signals(f.create_group("signals", track_order=True), arrays)
            if joints:
                group = f.create_group("joints", track_order=True)
                for joint, chans in joints.items():
                    _write_signals(group.create_group(joint, track_order=True), chans)

    return _atomic_write(Path(path), write)


def _write_signals(group: h5py.Group, arrays: Mapping[str, NDArray[np.float64]]) -> None:
    for name, arr in arrays.items():
        ds = group.create_dataset(name, data=arr)
        ds.attrs["unit"] = unit_from_name(name)


def joint_names(meta: RunMeta) -> list[str]:
    """The run's joints in its rig's order (one unnamed "" for a run of one joint without a rig)."""
    if meta.rig is None:
        return [meta.joint or ""]
    return [str(j.get("name", "")) for j in meta.rig.get("joints", [])] or [meta.joint or ""]


def read_joints(path: str | os.PathLike[str]) -> tuple[RunMeta, dict[str, dict[str, NDArray[np.float64]]]]:
    """Metadata and every joint's channels by joint name, in the rig's order (a file of one joint:
    its channels under its joint's name, "" without one)."""

    def read(f: h5py.File) -> tuple[RunMeta, dict[str, dict[str, NDArray[np.float64]]]]:
        meta = _meta_from_file(f)
        others = f.get("joints", {})
        out: dict[str, dict[str, NDArray[np.float64]]] = {}
        for joint in joint_names(meta):
            group = f["signals"] if joint == (meta.joint or "") else others.get(joint)
            if group is not None:
                out[joint] = {name: np.asarray(group[name][()], dtype=np.float64) for name in group}
        return meta, out

    return _with_h5(path, "r", read)


def read_meta(path: str | os.PathLike[str]) -> RunMeta:
    """The metadata of a run file, without reading the signals."""
    return _with_h5(path, "r", _meta_from_file)


def read_run(path: str | os.PathLike[str]) -> tuple[RunMeta, dict[str, NDArray[np.float64]]]:
    """Metadata and all channels (in the stored order, ``t_s`` first) of a run file."""

    def read(f: h5py.File) -> tuple[RunMeta, dict[str, NDArray[np.float64]]]:
        meta = _meta_from_file(f)
        group = f["signals"]
        return meta, {name: np.asarray(group[name][()], dtype=np.float64) for name in group}

    return _with_h5(path, "r", read)


def read_units(path: str | os.PathLike[str]) -> dict[str, str]:
    """The ``unit`` attribute of every channel, keyed by channel name."""

    def read(f: h5py.File) -> dict[str, str]:
        group = f["signals"]
        return {name: str(group[name].attrs.get("unit", "")) for name in group}

    return _with_h5(path, "r", read)


def update_meta(path: str | os.PathLike[str], **changes: Any) -> RunMeta:
    """Change metadata fields (e.g. ``status``, ``metrics``, ``duration_s``) in place.

    The signals are not touched. The new metadata is validated before anything is written;
    unknown fields raise, and ``run_id`` cannot change (it is the file's name). Returns the
    updated RunMeta.
    """
    if "run_id" in changes:
        raise ValueError("run_id cannot be changed; it names the run file")

    def update(f: h5py.File) -> RunMeta:
        old = _meta_from_file(f)
        new = RunMeta.model_validate({**old.model_dump(), **changes})
        f.attrs["meta_json"] = new.to_json()
        f.flush()
        return new

    new = _with_h5(path, "r+", update)
    _fsync_path(Path(path))
    return new


def _format_rows(columns: list[NDArray[np.float64]], start: int, stop: int) -> str:
    # repr() of a Python float is the shortest string that parses back to the same float.
    cols = [list(map(repr, c[start:stop].tolist())) for c in columns]
    return "".join(line + "\n" for line in map(",".join, zip(*cols, strict=True)))


def iter_csv(path_h5: str | os.PathLike[str], *, chunk_rows: int = 4096) -> Iterator[str]:
    """The run's signals as CSV text in chunks, for streaming (e.g. an HTTP download).

    The first chunk is the header (channel names, ``t_s`` first); then ``chunk_rows`` rows per
    chunk, every float in its shortest repr-exact form (``float(text)`` gives the stored value
    back bit for bit; NaN/inf as ``nan``/``inf``). The file is read fully and closed before the
    first chunk is yielded, so a slow consumer never holds the HDF5 lock.
    """
    _, joints = read_joints(path_h5)
    if len(joints) > 1:  # a rig's run: the time once, then each joint's channels under its name
        first = next(iter(joints.values()))
        names = ["t_s"]
        columns = [first["t_s"]]
        for joint, chans in joints.items():
            for k, v in chans.items():
                if k != "t_s":
                    names.append(f"{joint}_{k}")
                    columns.append(v)
    else:
        channels = next(iter(joints.values()))
        names = ["t_s", *(k for k in channels if k != "t_s")]
        columns = [channels[k] for k in names]
    n = columns[0].size
    yield ",".join(names) + "\n"
    for start in range(0, n, chunk_rows):
        yield _format_rows(columns, start, min(start + chunk_rows, n))


def export_csv(path_h5: str | os.PathLike[str], out_path: str | os.PathLike[str]) -> Path:
    """Write the run's signals as CSV (see ``iter_csv``) atomically to ``out_path``."""
    chunks = iter_csv(path_h5)

    def write(tmp: Path) -> None:
        with open(tmp, "w", encoding="utf-8", newline="") as fh:
            fh.writelines(chunks)

    return _atomic_write(Path(out_path), write)
