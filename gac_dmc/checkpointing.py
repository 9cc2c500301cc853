"""Orbax checkpoints of nested dicts of numpy arrays and JSON values; nothing is pickled.

A tree is saved as two orbax items: `arrays`, a flat dict of the non-empty numpy arrays keyed by
their path, and `meta`, JSON holding everything else with each array replaced by a reference.
Every array and the JSON itself carry a CRC32, verified on every read.
"""

from __future__ import annotations

import json
import logging
import os
import sys
import zlib
from typing import Any, Callable

import numpy as np

from gac_dmc import kill_points

# 2 added the checksum of meta's JSON; format 1 (arrays checksummed only) is still read.
FORMAT_VERSION = 2
READABLE_FORMATS = (1, 2)
_ARRAY, _EMPTY = "__array__", "__empty_array__"


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be read (missing, truncated, corrupt); the message names it."""


class IncompatibleCheckpoint(CheckpointError):
    """A readable checkpoint from another format version or config: every one will fail alike."""


class CheckpointWriteError(RuntimeError):
    """A save that failed (disk full, permissions); earlier checkpoints are untouched."""


def _crc32(array: np.ndarray) -> int:
    return zlib.crc32(np.ascontiguousarray(array).view(np.uint8).reshape(-1))


def _json_crc32(meta: dict[str, Any]) -> int:
    """Of meta's JSON without its own checksum; sorted keys, as json reads it back."""
    content = {k: v for k, v in meta.items() if k != "crc32"}
    return zlib.crc32(json.dumps(content, sort_keys=True).encode())


def _drop_closed_loop_errors(default_hook):
    """After a failed orbax read, tensorstore's remaining reads call back into orbax's closed
    event loop; that is noise after an error we already report, so only that one is dropped."""

    def hook(unraisable) -> None:
        if not (isinstance(unraisable.exc_value, RuntimeError)
                and str(unraisable.exc_value) == "Event loop is closed"):
            default_hook(unraisable)

    hook.drops_closed_loop_errors = True
    return hook


class _DropAbandonedReads(logging.Filter):
    """A failed orbax read abandons its sibling reads, which fail alike or never finish; asyncio
    logs each when it is collected, at a moment that varies. gac_dmc uses asyncio only via orbax."""

    _MESSAGES = ("Task exception was never retrieved", "Future exception was never retrieved",
                 "Task was destroyed but it is pending")

    def filter(self, record: logging.LogRecord) -> bool:
        return not record.getMessage().startswith(self._MESSAGES)


def _ocp():
    # orbax pulls in JAX; import it when a checkpoint is actually touched, on JAX's CPU backend.
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    import orbax.checkpoint as ocp
    # orbax logs every save, and failures with tracebacks; gac_dmc reports failures itself.
    logging.getLogger("absl").setLevel(logging.CRITICAL)
    asyncio_logger = logging.getLogger("asyncio")
    if not any(isinstance(f, _DropAbandonedReads) for f in asyncio_logger.filters):
        asyncio_logger.addFilter(_DropAbandonedReads())
    if not getattr(sys.unraisablehook, "drops_closed_loop_errors", False):
        sys.unraisablehook = _drop_closed_loop_errors(sys.unraisablehook)
    return ocp


def split_tree(tree: Any, path: str = "") -> tuple[Any, dict[str, np.ndarray]]:
    """Replaces each non-empty array by a reference; returns the JSON skeleton and the arrays."""
    arrays: dict[str, np.ndarray] = {}

    def walk(node: Any, path: str) -> Any:
        if isinstance(node, dict):
            return {str(k): walk(v, f"{path}/{k}" if path else str(k)) for k, v in node.items()}
        if isinstance(node, (list, tuple)):
            return [walk(v, f"{path}/{i}") for i, v in enumerate(node)]
        if isinstance(node, (np.ndarray, np.generic)):
            node = np.asarray(node)
            if node.size == 0:  # orbax refuses zero-size arrays
                return {_EMPTY: {"dtype": node.dtype.str, "shape": list(node.shape)}}
            arrays[path] = node
            return {_ARRAY: path, "crc32": _crc32(node)}
        if node is None or isinstance(node, (bool, int, float, str)):
            return node
        raise TypeError(f"cannot checkpoint {type(node).__name__} at {path!r}: "
                        "use numpy arrays or JSON values")

    return walk(tree, path), arrays


def flatten_tree(tree: Any, path: str = "") -> dict[str, Any]:
    """Every leaf of a saved tree (array or JSON value) by its path, "agent/actor/net.0.weight"."""
    if isinstance(tree, dict):
        items = tree.items()
    elif isinstance(tree, (list, tuple)):
        items = enumerate(tree)
    else:
        return {path: tree}
    return {k: v for key, node in items
            for k, v in flatten_tree(node, f"{path}/{key}" if path else str(key)).items()}


def tree_differences(a: Any, b: Any) -> tuple[list[str], list[str], list[str]]:
    """Paths where two saved trees differ bit for bit (dtype, shape, bytes; JSON type and value),
    the paths only `a` has, and those only `b` has."""
    flat_a, flat_b = flatten_tree(a), flatten_tree(b)

    def same(x: Any, y: Any) -> bool:
        if isinstance(x, (np.ndarray, np.generic)) or isinstance(y, (np.ndarray, np.generic)):
            x, y = np.asarray(x), np.asarray(y)
            return x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()
        return type(x) is type(y) and x == y

    shared = [p for p in flat_a if p in flat_b]
    return ([p for p in shared if not same(flat_a[p], flat_b[p])],
            [p for p in flat_a if p not in flat_b], [p for p in flat_b if p not in flat_a])


def join_tree(skeleton: Any, arrays: dict[str, np.ndarray]) -> Any:
    """Inverse of split_tree; raises CheckpointError for a missing or altered array."""
    if isinstance(skeleton, dict):
        if _ARRAY in skeleton:
            key = skeleton[_ARRAY]
            if key not in arrays:
                raise CheckpointError(f"array {key} is missing")
            array = np.asarray(arrays[key])
            if "crc32" in skeleton and _crc32(array) != skeleton["crc32"]:  # early files had none
                raise CheckpointError(f"array {key} fails its checksum")
            return array
        if _EMPTY in skeleton:
            spec = skeleton[_EMPTY]
            return np.zeros(spec["shape"], dtype=np.dtype(spec["dtype"]))
        return {k: join_tree(v, arrays) for k, v in skeleton.items()}
    if isinstance(skeleton, list):
        return [join_tree(v, arrays) for v in skeleton]
    return skeleton


def _handler_registry(ocp, saving: Callable[[], str]):
    """The `meta` and `arrays` handlers; `arrays` writes numpy arrays without copying them.

    orbax's default NumpyHandler deep-copies every array before writing (a guard for async
    saves against later mutation); our saves are synchronous, so that copy only doubles peak
    memory (a full replay is most of a checkpoint). `saving()` names the step folder being
    written, for the test hook's kill points.
    """
    types = ocp.type_handlers.create_type_handler_registry(
        (np.ndarray, ocp.type_handlers.NumpyHandler(deepcopy_host_arrays=False)))
    arrays = ocp.PyTreeCheckpointHandler(type_handler_registry=types)
    if kill_points.ARMED:
        arrays.finalize = _between_kill_points(arrays.finalize, saving)
    registry = ocp.handlers.DefaultCheckpointHandlerRegistry()
    registry.add("meta", ocp.args.JsonSave, ocp.JsonCheckpointHandler())
    registry.add("arrays", ocp.args.PyTreeSave, arrays)
    return registry


def _between_kill_points(finalize: Callable[[Any], None], saving: Callable[[], str]):
    """orbax finalizes `arrays` after every item is written into `<step>.orbax-checkpoint-tmp`
    (`meta` already finalized) and before it renames that folder to `<step>`: the two moments a
    kill inside a save can leave behind, as the points `after_arrays` and `before_commit`."""

    def finalize_between(directory: Any) -> None:
        kill_points.kill_at("save", saving(), "after_arrays")
        finalize(directory)
        kill_points.kill_at("save", saving(), "before_commit")

    return finalize_between


class CheckpointStore:
    """One folder of step-numbered orbax checkpoints, written by one process (the trainer)."""

    def __init__(self, directory: str, max_to_keep: int | None = None, read_only: bool = False):
        ocp = _ocp()
        self.directory = os.path.abspath(directory)
        self._saving = ""  # "<folder>/<step>" while a save runs: the name of its kill points
        options = ocp.CheckpointManagerOptions(
            max_to_keep=max_to_keep, enable_async_checkpointing=False, create=not read_only,
            read_only=read_only, cleanup_tmp_directories=not read_only)
        registry = _handler_registry(ocp, lambda: self._saving)
        self._manager = ocp.CheckpointManager(self.directory, options=options,
                                              handler_registry=registry)

    def save(self, step: int, tree: dict[str, Any], metadata: dict[str, Any]) -> None:
        """Writes `<step>` atomically: orbax writes a tmp folder and renames it when complete."""
        ocp = _ocp()
        skeleton, arrays = split_tree(tree)
        meta = {"format_version": FORMAT_VERSION, "step": step, "metadata": metadata,
                "tree": skeleton}
        meta["crc32"] = _json_crc32(meta)
        items = {"meta": ocp.args.JsonSave(meta)}
        self._saving = f"{os.path.basename(self.directory)}/{step}"
        if arrays:
            items["arrays"] = ocp.args.PyTreeSave(arrays)
        try:
            self._manager.save(step, args=ocp.args.Composite(**items), force=True)
            self._manager.wait_until_finished()
        except Exception as e:  # orbax and tensorstore wrap OS errors in many types
            raise CheckpointWriteError(f"cannot write checkpoint {step} in {self.directory}: "
                                       f"{' '.join(str(e).split())}") from e

    def steps(self) -> list[int]:
        """Finalized steps, oldest first."""
        return finalized_steps(self.directory)

    def quarantine(self, step: int) -> str:
        """Moves an unreadable step aside (kept for inspection, never listed) and returns where."""
        src = os.path.join(self.directory, str(step))
        dst = f"{src}.corrupt"
        os.replace(src, dst)
        self._manager.reload()
        return dst

    def restore(self, step: int) -> tuple[dict[str, Any], dict[str, Any]]:
        """The tree and metadata saved at `step`."""
        return restore_path(os.path.join(self.directory, str(step)))

    def close(self) -> None:
        self._manager.close()


def finalized_steps(directory: str) -> list[int]:
    """Steps whose folder is complete, oldest first, by listing only: safe for any reader process.

    orbax writes `<step>.orbax-checkpoint-tmp` and renames it to `<step>` on commit.
    """
    if not os.path.isdir(directory):
        return []
    return sorted(int(name) for name in os.listdir(directory)
                  if name.isdigit() and os.path.isdir(os.path.join(directory, name)))


def requested_steps(directory: str, step: int | None, kind: str) -> list[int]:
    """The finalized steps in `directory` (a run's `kind` checkpoints: full or policy), or only
    `step`; where that cannot be met, a ValueError says what is there."""
    steps = finalized_steps(directory)
    if not steps:
        raise ValueError(f"{directory} holds no {kind} checkpoint yet")
    if step is None:
        return steps
    if step not in steps:
        raise ValueError(f"no {kind} checkpoint at step {step}; there are: "
                         f"{', '.join(map(str, steps))}")
    return [step]


def read_metadata(path: str) -> dict[str, Any]:
    """The metadata saved with a checkpoint folder (env step, kind, config), without its arrays."""
    return _read_meta(os.path.abspath(path))["metadata"]


def _read_meta(path: str) -> dict[str, Any]:
    if not os.path.isdir(path):
        raise CheckpointError(f"no checkpoint folder at {path}")
    if not os.path.isdir(os.path.join(path, "meta")):
        raise CheckpointError(f"{path} is not a gac_dmc checkpoint (no meta item)")
    ocp = _ocp()
    try:
        meta = ocp.Checkpointer(ocp.JsonCheckpointHandler()).restore(os.path.join(path, "meta"))
    except Exception as e:  # orbax raises many types for unreadable files
        raise CheckpointError(f"cannot read {path}/meta: {e}") from e
    if not isinstance(meta, dict):
        raise CheckpointError(f"{path}/meta is not a JSON object")
    if meta.get("format_version") not in READABLE_FORMATS:
        raise IncompatibleCheckpoint(
            f"{path} has checkpoint format {meta.get('format_version')!r}, this gac_dmc reads "
            f"formats {', '.join(map(str, READABLE_FORMATS))}; use the gac_dmc version that "
            "wrote it")
    if meta["format_version"] >= 2 and meta.get("crc32") != _json_crc32(meta):
        raise CheckpointError(f"{path} is corrupt: meta fails its checksum")
    if not isinstance(meta.get("metadata"), dict):  # format 1 has no checksum to catch an edit
        raise CheckpointError(f"{path} is corrupt: meta holds no metadata object")
    return meta


def restore_path(path: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """Reads one checkpoint folder, from any store or copied from elsewhere, without pickle."""
    path = os.path.abspath(path)
    meta = _read_meta(path)
    ocp = _ocp()
    arrays: dict[str, np.ndarray] = {}
    if os.path.isdir(os.path.join(path, "arrays")):
        try:
            arrays = ocp.PyTreeCheckpointer().restore(os.path.join(path, "arrays"))
        except Exception as e:
            raise CheckpointError(f"cannot read {path}/arrays: {e}") from e
    try:
        tree = join_tree(meta["tree"], arrays)
    except CheckpointError as e:
        raise CheckpointError(f"{path} is corrupt: {e}") from None
    return tree, meta["metadata"]
