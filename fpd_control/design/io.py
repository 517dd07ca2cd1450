"""Design files: :class:`~fpd_control.FPDDesign` written to and read from ``.npz`` archives.

A file holds the design's arrays and scalars as plain numpy arrays (no pickle), a tag and a
version. Reading checks everything before a design is built from it: the tag and version, the
set of fields, their kinds (numbers, and a string for ``method``), the shapes implied by
``A`` and ``B``, finite values and positive definite covariances. :meth:`FPDDesign.save`
and :meth:`FPDDesign.load` call :func:`write_design` and :func:`read_design`.
"""

import os
import typing

import numpy as np

from ..errors import FPDArgumentError, FPDError, FPDFileError
from ..numerics.validation import as_matrix, as_vector

__all__ = ["ARRAY_FIELDS", "SCALAR_FIELDS", "write_design", "read_design"]

#: The array fields of an FPDDesign, in the order of its attributes.
ARRAY_FIELDS = (
    "A",
    "B",
    "Sigma",
    "Gamma",
    "noise_cov",
    "ideal_state",
    "ideal_input",
    "K",
    "k0",
    "S",
    "M",
    "E",
    "controller_cov",
    "ideal_gain",
    "integral_action",
)
#: The scalar fields of an FPDDesign.
SCALAR_FIELDS = ("kl_rate", "horizon", "method", "dt")

_V1_ARRAY_FIELDS = ARRAY_FIELDS[:13]  # files of version 1 lack the last two
_FILE_TAG = "fpd_control.FPDDesign"
_FILE_VERSION = 2
_FILE_KEYS_META = ("__tag__", "__version__")
# numpy dtype kinds each field may have (the others: "fiu")
_FIELD_KINDS = {"kl_rate": "f", "dt": "f", "horizon": "iu", "method": "U", "E": "fc"}


def write_design(design, path):
    """Write ``design`` to ``path`` (a path or a binary file object) as a ``.npz`` archive.

    See :meth:`FPDDesign.save <fpd_control.FPDDesign.save>` for the errors.
    """
    data = {name: getattr(design, name) for name in ARRAY_FIELDS}
    data["kl_rate"] = np.float64(design.kl_rate)
    data["horizon"] = np.int64(-1 if design.horizon is None else design.horizon)
    data["method"] = np.str_("" if design.method is None else design.method)
    data["dt"] = np.float64(np.nan if design.dt is True else design.dt)
    data["__tag__"] = np.str_(_FILE_TAG)
    data["__version__"] = np.int64(_FILE_VERSION)
    if hasattr(path, "write") and callable(path.write):
        np.savez(path, **data)
        return
    path = _as_path(path, "save")
    if os.path.isdir(path):
        raise FPDFileError(
            f"path {path!r} is a directory; give a file name, e.g. "
            f"{os.path.join(path, 'design.npz')!r}"
        )
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise FPDFileError(f"cannot write {path!r}: the folder {folder!r} does not exist")
    try:
        with open(path, "wb") as f:  # np.savez(path) would append ".npz" to other names
            np.savez(f, **data)
    except OSError as exc:
        raise FPDFileError(
            f"cannot write FPDDesign file {path!r}: {type(exc).__name__}: {exc}"
        ) from None


def read_design(path):
    """The keyword arguments of the FPDDesign written to ``path`` by :func:`write_design`,
    every field checked.

    See :meth:`FPDDesign.load <fpd_control.FPDDesign.load>` for the errors.
    """
    if not (hasattr(path, "read") and callable(path.read)):
        path = _as_path(path, "load")
    where = repr(getattr(path, "name", path)) if not isinstance(path, str) else repr(path)
    data = _read_archive(path, where)
    if str(data.get("__tag__", "")) != _FILE_TAG:
        raise FPDFileError(f"{where} is not an FPDDesign file (no {_FILE_TAG!r} tag)")
    try:
        return _checked_fields(data)
    except (_Inconsistent, FPDError) as exc:
        raise FPDFileError(f"FPDDesign file {where} is inconsistent: {exc}") from None


def _read_archive(path, where):
    """Every array of the ``.npz`` archive at ``path``, read without pickle."""
    try:
        f = np.load(path, allow_pickle=False)
        if not isinstance(f, np.lib.npyio.NpzFile):
            raise FPDFileError(
                f"{where} holds a single array (.npy format), not an FPDDesign archive (.npz)"
            )
        with f:
            return {k: f[k] for k in f.files}
    except FPDFileError:
        raise
    except Exception as exc:  # noqa: BLE001 - any failure to parse is an unreadable file
        # (zipfile, zlib, numpy's format parser and the OS each raise their own classes)
        raise FPDFileError(
            f"{where} is not a readable FPDDesign file ({type(exc).__name__}: {exc})"
        ) from None


class _Inconsistent(Exception):
    """Internal: a loaded field fails its check (turned into an FPDFileError)."""


def _as_path(path, what):
    if isinstance(path, (str, os.PathLike)):
        try:
            return os.fspath(path)
        except TypeError:
            pass
    raise FPDArgumentError(
        f"FPDDesign.{what}() needs path as a str, an os.PathLike or a binary "
        f"file object, got {type(path).__name__} {path!r:.40}"
    )


class _Scalars(typing.NamedTuple):
    """The scalar fields of a design file, checked (``horizon = -1``: stationary)."""

    horizon: int
    method: str
    dt: float
    kl_rate: float


def _checked_fields(data):
    """The keyword arguments of FPDDesign from a loaded file, each field checked.

    Raises :class:`_Inconsistent` (or a validation error) for anything a design written by
    :func:`write_design` could not contain.
    """
    version = _file_version(data)
    fields = _V1_ARRAY_FIELDS if version == 1 else ARRAY_FIELDS
    _check_field_set(data, fields)
    scalars = _checked_scalars(data)
    _check_arrays(data, scalars.horizon, version)
    out = {k: data[k] for k in fields}
    out.update(
        kl_rate=scalars.kl_rate,
        horizon=None if scalars.horizon == -1 else scalars.horizon,
        method=scalars.method or None,
        dt=True if np.isnan(scalars.dt) else scalars.dt,
    )
    return out


def _file_version(data):
    """The file's format version: 1 or the current one."""
    version = data.get("__version__")
    if not (
        isinstance(version, np.ndarray)
        and version.shape == ()
        and version.dtype.kind in "iu"
        and int(version) in (1, _FILE_VERSION)
    ):
        raise _Inconsistent(
            f"unsupported file version {version!r} (this version reads 1 and {_FILE_VERSION})"
        )
    return int(version)


def _check_field_set(data, fields):
    """Exactly the fields of the version, each of a kind it may have (numbers, and a string
    for ``method``)."""
    expected = set(fields) | set(SCALAR_FIELDS) | set(_FILE_KEYS_META)
    missing, extra = sorted(expected - set(data)), sorted(set(data) - expected)
    if missing:
        raise _Inconsistent(f"it lacks fields {missing}")
    if extra:
        raise _Inconsistent(f"it has unexpected fields {extra}")
    for k in fields + SCALAR_FIELDS:
        if data[k].dtype.kind not in _FIELD_KINDS.get(k, "fiu"):
            raise _Inconsistent(f"{k} has entries of type {data[k].dtype}")


def _checked_scalars(data):
    """The scalar fields: a known method, a positive ``dt`` (nan: ``True``), a horizon of -1
    (stationary) or positive, and a finite KL rate exactly for a stationary design."""
    for k in SCALAR_FIELDS:
        if data[k].shape != ():
            raise _Inconsistent(f"{k} must be a scalar, got shape {data[k].shape}")
    horizon, method = int(data["horizon"]), str(data["method"])
    dt, kl = float(data["dt"]), float(data["kl_rate"])
    if method not in ("", "slycot", "scipy"):
        raise _Inconsistent(f"method {method!r} is not '', 'slycot' or 'scipy'")
    if not (np.isnan(dt) or (np.isfinite(dt) and dt > 0)):
        raise _Inconsistent(f"dt must be positive (or nan for True), got {dt}")
    if horizon < -1 or horizon == 0:
        raise _Inconsistent(f"horizon must be -1 (stationary) or positive, got {horizon}")
    if (horizon == -1) != np.isfinite(kl):
        raise _Inconsistent(f"kl_rate {kl} does not fit horizon {horizon}")
    return _Scalars(horizon, method, dt, kl)


def _check_arrays(data, horizon, version):
    """The plant and the ideal (shapes implied by ``A`` and ``B``, finite, covariances
    positive definite), then the design's arrays (one per step of a finite ``horizon``)."""
    A = as_matrix(data["A"], "A")
    if A.shape[0] != A.shape[1]:
        raise _Inconsistent(f"A must be square, got {A.shape}")
    n = A.shape[0]
    m = as_matrix(data["B"], "B", (n, None)).shape[1]
    for k in ("Sigma", "noise_cov"):
        as_matrix(data[k], k, (n, n), spd=True)
    as_matrix(data["Gamma"], "Gamma", (m, m), spd=True)
    as_vector(data["ideal_state"], "ideal_state", n)
    as_vector(data["ideal_input"], "ideal_input", m)
    lead = () if horizon == -1 else (horizon,)
    shapes = {
        "K": lead + (m, n),
        "k0": lead + (m,),
        "S": lead + (n, n),
        "M": lead + (n, n),
        "E": lead + (n,),
        "controller_cov": lead + (m, m),
    }
    if version > 1:
        ni = data["integral_action"].shape[0] if data["integral_action"].ndim == 2 else -1
        shapes.update(ideal_gain=(m, n), integral_action=(max(ni, 0), n - max(ni, 0)))
    for k, shape in shapes.items():
        if data[k].shape != shape:
            raise _Inconsistent(
                f"{k} must be {shape} for n = {n}, m = {m}, horizon {horizon}, got {data[k].shape}"
            )
        if not np.all(np.isfinite(data[k])):
            raise _Inconsistent(f"{k} has NaN or Inf entries")
    for G in data["controller_cov"].reshape(-1, m, m):
        as_matrix(G, "controller_cov", (m, m), spd=True)
