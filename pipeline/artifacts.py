"""Typed artifacts passed between stages, and their byte-deterministic (de)serialisation.

An artifact is plain data: a frozen dataclass of numpy arrays plus a ``metrics`` dict of floats.
``save(folder)`` writes ``arrays.npz`` (fixed zip timestamps, so equal content gives equal bytes),
``artifact.json`` (kind, metrics, small JSON info) and, for meshes, a ``mesh.ply`` for people to open.
``load_artifact(folder)`` gives back an equal artifact.

Each stage declares the arrays it writes with an :class:`ArtifactSchema` (name, dtype, shape, meaning
of every vertex field, face field and named array, and the metrics it always reports); the engine
checks a stage's output against it when the stage returns and again when the next stage reads it, so
the contract between stages lives in code, not in docstrings.
"""

from __future__ import annotations

import io
import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Union

import numpy as np

ARTIFACT_JSON = "artifact.json"
ARRAYS_NPZ = "arrays.npz"
_ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)


def write_npz(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    """Write arrays to an .npz whose bytes depend only on the arrays (sorted names, fixed timestamps)."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_STORED) as zf:
        for name in sorted(arrays):
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.ascontiguousarray(arrays[name]), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_EPOCH)
            info.external_attr = 0o644 << 16
            zf.writestr(info, buf.getvalue())


def read_npz(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as data:
        return {name: data[name] for name in data.files}


def _freeze(a: np.ndarray) -> np.ndarray:
    a = np.array(a, copy=True)
    a.setflags(write=False)
    return a


def _json_float(x: Any) -> Any:
    x = float(x)
    return x if np.isfinite(x) else None


@dataclass(frozen=True)
class MeshArtifact:
    """A triangle mesh with optional per-vertex / per-face fields and other named arrays.

    V: (n,3) float64 vertex positions; F: (m,3) int64 faces (CCW = outward);
    vertex_fields[name]: (n,...) arrays; face_fields[name]: (m,...) arrays;
    arrays[name]: any other arrays (e.g. an energy history); metrics: name -> float; info: small JSON.
    """

    V: np.ndarray
    F: np.ndarray
    vertex_fields: Mapping[str, np.ndarray] = field(default_factory=dict)
    face_fields: Mapping[str, np.ndarray] = field(default_factory=dict)
    arrays: Mapping[str, np.ndarray] = field(default_factory=dict)
    metrics: Mapping[str, float] = field(default_factory=dict)
    info: Mapping[str, Any] = field(default_factory=dict)

    kind = "mesh"

    def __post_init__(self):
        V = np.asarray(self.V, dtype=np.float64)
        F = np.asarray(self.F, dtype=np.int64)
        if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3:
            raise ValueError(f"MeshArtifact needs V (n,3) and F (m,3), got {V.shape} and {F.shape}")
        for name, arr in self.vertex_fields.items():
            if len(arr) != len(V):
                raise ValueError(f"vertex field {name!r} has {len(arr)} rows for {len(V)} vertices")
        for name, arr in self.face_fields.items():
            if len(arr) != len(F):
                raise ValueError(f"face field {name!r} has {len(arr)} rows for {len(F)} faces")
        object.__setattr__(self, "V", _freeze(V))
        object.__setattr__(self, "F", _freeze(F))
        for attr in ("vertex_fields", "face_fields", "arrays"):
            object.__setattr__(self, attr, {k: _freeze(v) for k, v in sorted(getattr(self, attr).items())})
        object.__setattr__(self, "metrics", {k: float(v) for k, v in sorted(self.metrics.items())})
        object.__setattr__(self, "info", json.loads(json.dumps(dict(self.info), sort_keys=True)))

    def save(self, folder: Path) -> list[str]:
        """Write the artifact into ``folder``; returns the written file names."""
        folder.mkdir(parents=True, exist_ok=True)
        arrays = {"V": self.V, "F": self.F}
        arrays.update({f"vertex.{k}": v for k, v in self.vertex_fields.items()})
        arrays.update({f"face.{k}": v for k, v in self.face_fields.items()})
        arrays.update({f"array.{k}": v for k, v in self.arrays.items()})
        write_npz(folder / ARRAYS_NPZ, arrays)
        meta = {"kind": self.kind, "metrics": {k: _json_float(v) for k, v in self.metrics.items()}, "info": self.info}
        (folder / ARTIFACT_JSON).write_text(json.dumps(meta, sort_keys=True, indent=1) + "\n")
        from pipeline.io import write_mesh

        write_mesh(folder / "mesh.ply", self.V, self.F)
        return [ARRAYS_NPZ, ARTIFACT_JSON, "mesh.ply"]

    @classmethod
    def load(cls, folder: Path) -> "MeshArtifact":
        meta = json.loads((folder / ARTIFACT_JSON).read_text())
        arrays = read_npz(folder / ARRAYS_NPZ)
        pick = lambda prefix: {k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)}
        metrics = {k: (np.nan if v is None else v) for k, v in meta["metrics"].items()}
        return cls(V=arrays["V"], F=arrays["F"], vertex_fields=pick("vertex."), face_fields=pick("face."),
                   arrays=pick("array."), metrics=metrics, info=meta.get("info", {}))

    def equals(self, other: "MeshArtifact") -> bool:
        """Exact equality of all arrays, metrics and info (NaN metrics compare equal)."""
        def same(a: Mapping, b: Mapping) -> bool:
            return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
        metrics_equal = self.metrics.keys() == other.metrics.keys() and all(
            (self.metrics[k] == other.metrics[k]) or (np.isnan(self.metrics[k]) and np.isnan(other.metrics[k]))
            for k in self.metrics)
        return (np.array_equal(self.V, other.V) and np.array_equal(self.F, other.F)
                and same(self.vertex_fields, other.vertex_fields) and same(self.face_fields, other.face_fields)
                and same(self.arrays, other.arrays) and metrics_equal and self.info == other.info)


ARTIFACT_TYPES: dict[str, type] = {"mesh": MeshArtifact}


def register_artifact_type(cls: type) -> type:
    """Register an artifact class (with ``kind``, ``save``, ``load``) so the engine can load it back."""
    ARTIFACT_TYPES[cls.kind] = cls
    return cls


def load_artifact(folder: Path):
    """Load whichever artifact type ``folder/artifact.json`` names."""
    kind = json.loads((folder / ARTIFACT_JSON).read_text())["kind"]
    return ARTIFACT_TYPES[kind].load(folder)


# --------------------------------------------------------------------------- declared contents


class ArtifactSchemaError(Exception):
    """An artifact does not hold what its stage declares (a bug in the stage, not a user error)."""


Dim = Union[int, str]


@dataclass(frozen=True)
class ArrayDecl:
    """One declared array: ``name``, numpy ``dtype`` name, ``shape`` and what it means.

    Shape entries: an int is a fixed size; ``"n"`` the vertex count, ``"m"`` the face count; any other
    name is a size shared by every array that uses it (e.g. ``"k"`` rulings in ``ruling_ends (k,2,3)``
    and ``ruling_length (k,)``), and ``"k+1"`` is one more than it (CSR pointers); ``"*"`` is any size.
    ``optional`` arrays may be absent.
    """

    name: str
    dtype: str
    shape: tuple[Dim, ...]
    meaning: str
    optional: bool = False

    def describe(self) -> str:
        dims = ", ".join(str(d) for d in self.shape)
        return f"{self.name} ({dims}) {self.dtype}{' [optional]' if self.optional else ''}: {self.meaning}"


def vertex(name: str, dtype: str, shape: tuple[Dim, ...], meaning: str, optional: bool = False) -> ArrayDecl:
    """A per-vertex field: its first dimension is the vertex count ``n``."""
    return ArrayDecl(name, dtype, ("n", *shape[1:]) if shape and shape[0] == "n" else ("n", *shape), meaning, optional)


def face(name: str, dtype: str, shape: tuple[Dim, ...], meaning: str, optional: bool = False) -> ArrayDecl:
    """A per-face field: its first dimension is the face count ``m``."""
    return ArrayDecl(name, dtype, ("m", *shape[1:]) if shape and shape[0] == "m" else ("m", *shape), meaning, optional)


def array(name: str, dtype: str, shape: tuple[Dim, ...], meaning: str, optional: bool = False) -> ArrayDecl:
    """A named array of any shape (an energy history, CSR tables, per-ruling data)."""
    return ArrayDecl(name, dtype, tuple(shape), meaning, optional)


@dataclass(frozen=True)
class ArtifactSchema:
    """What a stage's MeshArtifact holds beyond ``V (n,3) float64`` and ``F (m,3) int64``.

    ``check`` raises :class:`ArtifactSchemaError` when a declared array is missing (unless optional),
    has another dtype or shape, or when the artifact holds an array that is not declared, or a
    declared metric is missing: every array an artifact carries is declared, so nothing drifts.
    """

    vertex_fields: tuple[ArrayDecl, ...] = ()
    face_fields: tuple[ArrayDecl, ...] = ()
    arrays: tuple[ArrayDecl, ...] = ()
    metrics: Mapping[str, str] = field(default_factory=dict)   # name -> meaning, always present
    kind: str = "mesh"

    def check(self, art: Any, who: str) -> None:
        """Raise :class:`ArtifactSchemaError` naming ``who`` (e.g. "develop output") unless ``art``
        matches the declaration."""
        if getattr(art, "kind", None) != self.kind:
            raise ArtifactSchemaError(f"{who}: expected a {self.kind!r} artifact, got {type(art).__name__}")
        sizes: dict[str, int] = {"n": len(art.V), "m": len(art.F)}
        for group, decls in (("vertex field", self.vertex_fields), ("face field", self.face_fields),
                             ("array", self.arrays)):
            held = getattr(art, {"vertex field": "vertex_fields", "face field": "face_fields",
                                 "array": "arrays"}[group])
            declared = {d.name for d in decls}
            extra = sorted(set(held) - declared)
            if extra:
                raise ArtifactSchemaError(f"{who}: {group} {extra[0]!r} is not declared in the stage's schema")
            for d in decls:
                if d.name not in held:
                    if d.optional:
                        continue
                    raise ArtifactSchemaError(f"{who}: declared {group} {d.name!r} is missing")
                a = np.asarray(held[d.name])
                if a.dtype != np.dtype(d.dtype):
                    raise ArtifactSchemaError(f"{who}: {group} {d.name!r} has dtype {a.dtype}, declared {d.dtype}")
                if a.ndim != len(d.shape):
                    raise ArtifactSchemaError(f"{who}: {group} {d.name!r} has shape {a.shape}, declared "
                                              f"({', '.join(map(str, d.shape))})")
                for size, dim in zip(a.shape, d.shape):
                    if dim == "*":
                        continue
                    if isinstance(dim, int):
                        ok = size == dim
                    else:
                        sym, _, plus = dim.partition("+")
                        ok = sizes.setdefault(sym, size - int(plus or 0)) == size - int(plus or 0)
                    if not ok:
                        want = dim if isinstance(dim, int) else f"{dim} with {sym} = {sizes[sym]}"
                        raise ArtifactSchemaError(f"{who}: {group} {d.name!r} has shape {a.shape}, where a "
                                                  f"dimension should be {want}")
        missing = sorted(set(self.metrics) - set(art.metrics))
        if missing:
            raise ArtifactSchemaError(f"{who}: declared metric {missing[0]!r} is missing")

    def describe(self) -> list[str]:
        """One line per declared array and metric, for ``devfab stages --schema`` and the docs."""
        lines = [f"vertex field {d.describe()}" for d in self.vertex_fields]
        lines += [f"face field {d.describe()}" for d in self.face_fields]
        lines += [f"array {d.describe()}" for d in self.arrays]
        lines += [f"metric {k}: {v}" for k, v in self.metrics.items()]
        return lines
