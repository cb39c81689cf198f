"""The standard 3D Gaussian Splatting PLY layout (what the common splat viewers open).

One ``vertex`` element, binary little-endian float32 properties in this order::

    x y z nx ny nz f_dc_0 f_dc_1 f_dc_2 f_rest_0 .. f_rest_44 opacity scale_0 scale_1 scale_2 rot_0 rot_1 rot_2 rot_3

* ``f_dc_c``: degree-0 SH coefficient of channel c; ``f_rest_{c*15 + k}``: coefficient k+1 of channel c
  (channel-major: all 15 of red, then green, then blue).
* ``opacity`` is the logit, ``scale_i`` the log standard deviation (the raw parameters, as 3DGS stores them).
* ``rot_0..3`` = ``w, x, y, z`` (3DGS order); the map stores ``x, y, z, w`` and this module converts.
* ``nx ny nz`` are written as zeros and ignored on reading.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch

from dgslam.utils.io import atomic_path

Tensor = torch.Tensor

N_REST = 15  # SH coefficients of degrees 1..3 per channel


def ply_property_names(n_rest: int = N_REST) -> list[str]:
    """Vertex property names in file order."""
    return (
        ["x", "y", "z", "nx", "ny", "nz"]
        + [f"f_dc_{i}" for i in range(3)]
        + [f"f_rest_{i}" for i in range(3 * n_rest)]
        + ["opacity"]
        + [f"scale_{i}" for i in range(3)]
        + [f"rot_{i}" for i in range(4)]
    )


def write_ply(path: str | os.PathLike, params: dict[str, Tensor]) -> None:
    """Write raw Gaussian parameters (names of :data:`dgslam.gaussians.map.PARAM_NAMES`) as a 3DGS PLY."""
    p = {k: v.detach().to("cpu", torch.float32).numpy() for k, v in params.items()}
    n = p["means"].shape[0]
    names = ply_property_names()
    cols = np.empty((n, len(names)), dtype="<f4")
    cols[:, 0:3] = p["means"]
    cols[:, 3:6] = 0.0
    cols[:, 6:9] = p["sh_dc"][:, 0, :]
    cols[:, 9 : 9 + 3 * N_REST] = p["sh_rest"].transpose(0, 2, 1).reshape(n, 3 * N_REST)  # [N, 3, 15] channel-major
    o = 9 + 3 * N_REST
    cols[:, o] = p["opacity_logits"]
    cols[:, o + 1 : o + 4] = p["log_scales"]
    q = p["quats"]
    cols[:, o + 4 : o + 8] = np.stack([q[:, 3], q[:, 0], q[:, 1], q[:, 2]], 1)  # xyzw -> wxyz
    header = "ply\nformat binary_little_endian 1.0\n" f"element vertex {n}\n"
    header += "".join(f"property float {name}\n" for name in names) + "end_header\n"
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(header.encode("ascii"))
            f.write(np.ascontiguousarray(cols).tobytes())


_PLY_TYPES = {
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
    "uchar": "u1", "uint8": "u1", "char": "i1", "int8": "i1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
}  # fmt: skip


def read_ply(path: str | os.PathLike) -> dict[str, Tensor]:
    """Read a 3DGS PLY into raw float32 parameters (``quats`` as xyzw); lower SH degrees are zero-padded.

    Accepts binary little/big-endian files with properties in any order and extra properties
    (ignored); raises ``ValueError`` naming the file for anything else.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"PLY file not found: {path}")
    with open(path, "rb") as f:
        if f.readline().strip() != b"ply":
            raise ValueError(f"{path}: not a PLY file")
        fmt, n, props, elem, before, after = None, None, [], None, 0, 0
        while True:
            line = f.readline()
            if not line:
                raise ValueError(f"{path}: PLY header has no end_header")
            tok = line.decode("ascii", "replace").split()
            if not tok or tok[0] in ("comment", "obj_info"):
                continue
            if tok[0] == "end_header":
                break
            if tok[0] == "format":
                fmt = tok[1]
            elif tok[0] == "element":
                elem = tok[1]
                if elem == "vertex":
                    n = int(tok[2])
                elif n is None:
                    raise ValueError(f"{path}: element '{elem}' before 'vertex' is not supported")
            elif tok[0] == "property" and elem == "vertex":
                if tok[1] == "list":
                    raise ValueError(f"{path}: list property '{tok[-1]}' in vertex element is not supported")
                if tok[1] not in _PLY_TYPES:
                    raise ValueError(f"{path}: unknown PLY type '{tok[1]}' of property '{tok[2]}'")
                props.append((tok[2], _PLY_TYPES[tok[1]]))
        if fmt not in ("binary_little_endian", "binary_big_endian"):
            raise ValueError(f"{path}: PLY format '{fmt}' not supported (binary only)")
        if n is None:
            raise ValueError(f"{path}: no vertex element")
        endian = "<" if fmt == "binary_little_endian" else ">"
        dtype = np.dtype([(name, endian + t) for name, t in props])
        data = np.frombuffer(f.read(dtype.itemsize * n), dtype=dtype, count=n)
    names = set(dtype.names or ())
    need = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity"] + [f"scale_{i}" for i in range(3)] + [f"rot_{i}" for i in range(4)]
    missing = [k for k in need if k not in names]
    if missing:
        raise ValueError(f"{path}: not a 3DGS PLY, missing vertex properties {missing}")
    n_rest_total = sum(1 for k in names if k.startswith("f_rest_"))
    if n_rest_total % 3 or n_rest_total > 3 * N_REST:
        raise ValueError(f"{path}: {n_rest_total} f_rest_* properties; expected 3 * (0, 3, 8 or 15)")
    k_rest = n_rest_total // 3

    def col(name):
        return np.asarray(data[name], dtype=np.float32)

    def cols(names_):
        return np.stack([col(k) for k in names_], 1) if names_ else np.zeros((n, 0), np.float32)

    sh_rest = np.zeros((n, N_REST, 3), np.float32)
    if k_rest:
        rest = cols([f"f_rest_{i}" for i in range(3 * k_rest)]).reshape(n, 3, k_rest)
        sh_rest[:, :k_rest, :] = rest.transpose(0, 2, 1)
    rot = cols([f"rot_{i}" for i in range(4)])
    t = lambda a: torch.from_numpy(np.ascontiguousarray(a))  # noqa: E731
    return dict(
        means=t(cols(["x", "y", "z"])),
        log_scales=t(cols([f"scale_{i}" for i in range(3)])),
        quats=t(rot[:, [1, 2, 3, 0]]),  # wxyz -> xyzw
        opacity_logits=t(col("opacity")),
        sh_dc=t(cols(["f_dc_0", "f_dc_1", "f_dc_2"])[:, None, :]),
        sh_rest=t(sh_rest),
    )
