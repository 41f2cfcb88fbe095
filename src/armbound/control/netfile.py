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


def read_network(path: str | Path) -> StoredNetwork:
    """Read a ``network.npz``. Raises :class:`NetworkFileError` with the reason."""
    path = Path(path)
    if not path.is_file():
        raise NetworkFileError("no such file" if not path.exists() else "is not a file")
    if not zipfile.is_zipfile(path):
        raise NetworkFileError("not a network file (not an .npz archive)")
    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
    except Exception as exc:  # noqa: BLE001 - zip, pickle and format errors alike
        raise NetworkFileError(f"not a network file ({exc.__class__.__name__}: {exc})") from None
    missing = [k for k in _KEYS if k not in data]
    if missing:
        raise NetworkFileError(f"not a network file: it lacks {', '.join(missing)}")
    if str(data["format"]) != FORMAT:
        raise NetworkFileError(f"format {str(data['format'])!r}, expected {FORMAT!r}")
    theta = np.asarray(data["theta"], dtype=float)
    try:
        levels = tuple(data["grid_levels"]) if "grid_levels" in data else None
        net = RBFNetwork(
            data["centres"],
            data["eta2"],
            data["gamma"],
            float(data["varsigma"]),
            levels,
            inputs=data["inputs"],
            shift=data["shift"],
            scale=data["scale"],
            z_dim=int(data["z_dim"]),
            normalize=bool(data["normalize"]),
            signal=str(data["signal"]) if "signal" in data else "z2",
        )
    except (ValueError, TypeError) as exc:
        raise NetworkFileError(f"not a valid network: {exc}") from None
    if theta.shape != (net.n_outputs, net.n_nodes) or not np.all(np.isfinite(theta)):
        raise NetworkFileError(
            f"weights of shape {theta.shape} do not fit {net.n_outputs} joints x {net.n_nodes} nodes, or are not finite"
        )
    return StoredNetwork(net, theta, str(data["robot"]), [str(j) for j in data["joint_names"]])
