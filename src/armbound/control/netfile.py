"""network.npz: a network's definition and its weights, so that what it learned can be kept.

Every NN run writes one into its run folder. It holds everything the network's output depends
on: the centres and squared widths, which entries of Z it reads and how they are shifted and
scaled, whether phi is normalised, the weights theta_hat ``(n, l)`` at the end of the run, and
the robot and joint names it was learned on. ``[network] load = "PATH"`` starts a run from it.
The adaptation gains gamma and varsigma, and the law's signal, are stored for the record only: a run that loads the
file takes them from its own gains file (``gamma = 0`` keeps the weights frozen).

Plain NumPy: the file can be read without armbound (``numpy.load``).
"""

from __future__ import annotations

import io
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import NetworkFileError
from .rbf import RBFNetwork

#: Written into every file; a file without it, or with another value, is refused.
FORMAT = "armbound-network-1"
_KEYS = (
    "format",
    "centres",
    "eta2",
    "inputs",
    "shift",
    "scale",
    "z_dim",
    "normalize",
    "theta",
    "gamma",
    "varsigma",
    "robot",
    "joint_names",
)


@dataclass(frozen=True)
class StoredNetwork:
    """A network read from a file.

    Attributes:
        network: the network, with the stored gamma and varsigma.
        theta: the weights ``(n, l)``.
        robot: where the robot came from (an example-robot-data name or a URDF path).
        joint_names: the joints it was learned on, in order.
    """

    network: RBFNetwork
    theta: np.ndarray
    robot: str
    joint_names: list[str]


def network_bytes(network: RBFNetwork, theta: np.ndarray, robot: str, joint_names: list[str]) -> bytes:
    """The ``.npz`` file of ``network`` with weights ``theta`` ``(n, l)``."""
    theta = np.asarray(theta, dtype=float).reshape(network.n_outputs, network.n_nodes)
    # RBFNetwork.__post_init__ fills these in
    assert network.inputs is not None and network.shift is not None and network.scale is not None
    arrays = {
        "format": np.array(FORMAT),
        "centres": network.centres,
        "eta2": network.eta2,
        "inputs": network.inputs,
        "shift": network.shift,
        "scale": network.scale,
        "z_dim": np.array(network.z_dim),
        "normalize": np.array(bool(network.normalize)),
        "theta": theta,
        "gamma": network.gamma,
        "varsigma": np.array(float(network.varsigma)),
        "robot": np.array(str(robot)),
        "joint_names": np.array([str(j) for j in joint_names]),
        "signal": np.array(network.signal),
    }
    if network.grid_levels is not None:
        arrays["grid_levels"] = np.array(network.grid_levels)
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)  # type: ignore[arg-type]  # numpy's stub lets **arrays fill allow_pickle: bool
    return buf.getvalue()


#: The largest network a file may hold (the schema's cap on network.nodes) and the largest Z.
MAX_NODES, MAX_Z = 1 << 16, 6 * 64
#: The largest array read from an .npz file [bytes] (a network of MAX_NODES nodes over a
#: 6 x 64-entry Z is 200 MB).
MAX_ARRAY_BYTES = 256 * 2**20


def read_npz(
    source: bytes | str | Path,
    keys: dict[str, str],
    max_bytes: int = MAX_ARRAY_BYTES,
    error: type[Exception] = NetworkFileError,
) -> dict[str, np.ndarray]:
    """The arrays ``keys`` of an ``.npz`` archive that it holds, read one by one (any other
    member is never read). ``keys`` maps each name to the kinds of dtype it may have (numpy's
    ``dtype.kind`` letters: ``"f"`` float, ``"iu"`` integers, ``"b"`` bool, ``"U"`` text); an
    object array, another dtype or one above ``max_bytes`` is ``error`` before it is read."""
    try:
        archive = zipfile.ZipFile(io.BytesIO(source) if isinstance(source, bytes) else source)
    except (zipfile.BadZipFile, OSError, ValueError) as exc:
        raise error(f"not an .npz archive ({exc.__class__.__name__})") from None
    out: dict[str, np.ndarray] = {}
    with archive:
        names = set(archive.namelist())
        for key, kinds in keys.items():
            member = f"{key}.npy"
            if member not in names:
                continue
            try:
                info = archive.getinfo(member)
                if info.file_size > max_bytes + 4096:
                    raise error(f"{key}: {info.file_size} bytes, above the {max_bytes} armbound reads")
                with archive.open(info) as f:
                    version = np.lib.format.read_magic(f)
                    if version == (1, 0):
                        shape, _, dtype = np.lib.format.read_array_header_1_0(f)
                    else:
                        shape, _, dtype = np.lib.format.read_array_header_2_0(f)
                if dtype.hasobject or dtype.kind not in kinds or dtype.fields is not None:
                    raise error(f"{key}: an array of dtype {dtype}, expected {_KINDS.get(kinds, kinds)}")
                if int(np.prod(shape, dtype=np.float64)) * dtype.itemsize > max_bytes:
                    raise error(f"{key}: shape {tuple(shape)}, above the {max_bytes} bytes armbound reads")
                with archive.open(info) as f:
                    out[key] = np.lib.format.read_array(f, allow_pickle=False)
            except error:
                raise
            except Exception as exc:  # noqa: BLE001 - zip, header and data errors alike
                raise error(
                    f"{key}: cannot read it ({exc.__class__.__name__}: {' '.join(str(exc).split())[:120]})"
                ) from None
    return out


_KINDS = {"f": "floats", "fiu": "numbers", "iu": "integers", "b": "a bool", "U": "text"}
#: The arrays of a network file and the dtypes each may have.
_DTYPES = {
    "format": "U",
    "centres": "fiu",
    "eta2": "fiu",
    "inputs": "iu",
    "shift": "fiu",
    "scale": "fiu",
    "z_dim": "iu",
    "normalize": "b",
    "theta": "fiu",
    "gamma": "fiu",
    "varsigma": "fiu",
    "robot": "U",
    "joint_names": "U",
    "signal": "U",
    "grid_levels": "fiu",
}


def read_network(path: str | Path, data: bytes | None = None) -> StoredNetwork:
    """Read a ``network.npz`` (``data``: its bytes, when already read). Raises
    :class:`NetworkFileError` with the reason."""
    path = Path(path)
    if data is None:
        if not path.is_file():
            raise NetworkFileError("no such file" if not path.exists() else "is not a file")
        if not zipfile.is_zipfile(path):
            raise NetworkFileError("not a network file (not an .npz archive)")
    elif not zipfile.is_zipfile(io.BytesIO(data)):
        raise NetworkFileError("not a network file (not an .npz archive)")
    try:
        found = read_npz(data if data is not None else path, _DTYPES)
    except NetworkFileError as exc:
        raise NetworkFileError(f"not a network file: {exc}") from None
    missing = [k for k in _KEYS if k not in found]
    if missing:
        raise NetworkFileError(f"not a network file: it lacks {', '.join(missing)}")
    for k in ("format", "z_dim", "normalize", "varsigma", "robot", "signal"):
        if k in found and found[k].shape != ():
            raise NetworkFileError(f"{k}: shape {found[k].shape}, expected one value")
    if str(found["format"]) != FORMAT:
        raise NetworkFileError(f"format {str(found['format'])!r}, expected {FORMAT!r}")
    centres = np.asarray(found["centres"], dtype=float)
    if centres.ndim != 2 or not (1 <= centres.shape[0] <= MAX_NODES) or not (1 <= centres.shape[1] <= MAX_Z):
        raise NetworkFileError(
            f"centres: shape {centres.shape}, expected (nodes, inputs) with 1 .. {MAX_NODES} nodes "
            f"and 1 .. {MAX_Z} inputs"
        )
    for k in ("centres", "eta2", "shift", "scale", "gamma", "varsigma", "grid_levels"):
        if k in found and not np.all(np.isfinite(np.asarray(found[k], dtype=float))):
            raise NetworkFileError(f"{k}: not finite")
    z_dim = int(found["z_dim"])
    if not (1 <= z_dim <= MAX_Z):
        raise NetworkFileError(f"z_dim = {z_dim}: must be in 1 .. {MAX_Z}")

    theta = np.asarray(found["theta"], dtype=float)
    try:
        levels = tuple(found["grid_levels"]) if "grid_levels" in found else None
        net = RBFNetwork(
            centres,
            np.asarray(found["eta2"], dtype=float),
            np.asarray(found["gamma"], dtype=float),
            float(found["varsigma"]),
            levels,
            inputs=found["inputs"],
            shift=np.asarray(found["shift"], dtype=float),
            scale=np.asarray(found["scale"], dtype=float),
            z_dim=z_dim,
            normalize=bool(found["normalize"]),
            signal=str(found["signal"]) if "signal" in found else "z2",
        )
    except (ValueError, TypeError, IndexError) as exc:
        raise NetworkFileError(f"not a valid network: {exc}") from None
    if theta.shape != (net.n_outputs, net.n_nodes) or not np.all(np.isfinite(theta)):
        raise NetworkFileError(
            f"weights of shape {theta.shape} do not fit {net.n_outputs} joints x {net.n_nodes} nodes, or are not finite"
        )
    names = found["joint_names"]
    if names.ndim != 1:
        raise NetworkFileError(f"joint_names: shape {names.shape}, expected one name per joint")
    return StoredNetwork(net, theta, str(found["robot"]), [str(j) for j in names])
