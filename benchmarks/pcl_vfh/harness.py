"""Build and run the PCL reference of our VFH (``vfh_reference.cpp``, next to this file).

The harness links the system's PCL (Debian's ``libpcl-dev``, 1.13) and is compiled once per
source version into a cache directory (``$KEYFRAME_LFD_CACHE`` or ``~/.cache/keyframe_lfd``,
``pcl_vfh/<hash of source and flags>/``; the system's temp directory if that is not writable).
:func:`missing_toolchain` says why it cannot be built (no C++ compiler, no PCL headers), so that
tests can skip with that reason. PCL's flags come from ``pkg-config`` if it is installed, else
from the headers' usual place.

What the harness prints is parsed into a :class:`PCLReference`:

- ``vfh308``: ``pcl::VFHEstimation``'s signature as PCL 1.13 computes it. Its f2 and f3 parts are
  binned like f1, over [-pi, pi] (since PCL 1.10.1; up to 1.10.0 over [-1, 1]), so they use only
  bins 15-29 of their 45; :func:`vfh_signature_as_15` turns it into 15-bin histograms anyway.
- ``hist15["c_first"]``: ``pcl::computePairFeatures(c, n_mean, p_i, n_i)`` binned in the
  harness as the paper (and PCL up to 1.10.0) bins: f1 over [-pi, pi], f2 and f3 over [-1, 1].
  This is what ``keyframe_lfd.perception.vfh.vfh`` must match.
- ``hist15["p_first"]`` (the pair reversed) and ``hist15["unit_mean"]`` (a re-normalised mean
  normal), to show that neither choice is the discrepancy.

Usage as a script (prints the parsed records of one random segment)::

    python benchmarks/pcl_vfh/harness.py
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

SOURCE = Path(__file__).with_name("vfh_reference.cpp")
PKG_MODULES = ("pcl_features", "pcl_search", "pcl_kdtree", "pcl_common")
#: The timing peer of ``benchmarks/bench_perception.py`` (a shared library, see
#: :func:`build_library`) and the PCL modules it links besides :data:`PKG_MODULES`.
LIBRARY_SOURCE = Path(__file__).with_name("pcl_perception.cpp")
LIBRARY_MODULES = ("pcl_sample_consensus",)
CXXFLAGS = ("-O2", "-std=c++17", "-w")
N_BINS = 15


@dataclass(frozen=True)
class PCLReference:
    """What the harness printed for one segment.

    Attributes
    ----------
    pcl_version : str
        PCL release the harness was compiled against.
    centroid, normal_mean : arrays, shape (3,)
        ``VFHEstimation``'s centroid and its (not re-normalised) mean normal.
    vfh308 : array, shape (308,)
        ``VFHEstimation``'s signature: f1, f2, f3, f4 (45 bins each), viewpoint (128 bins).
    hist15 : dict of str to array, shape (45,)
        15-bin f1, f2, f3 histograms of ``computePairFeatures`` binned in the harness (see the
        module docstring), each summing to 1.
    pairs : array, shape (N, 5)
        With ``pairs=True``: ``valid, f1, f2, f3, f4`` of ``computePairFeatures(c, n_mean, p_i,
        n_i)`` per point; else shape (0, 5).
    normals : array, shape (N, 3)
        With ``pcl_normal_radius``: PCL's normals; else shape (0, 3).
    """

    pcl_version: str
    centroid: NDArray[np.float64]
    normal_mean: NDArray[np.float64]
    vfh308: NDArray[np.float64]
    hist15: dict[str, NDArray[np.float64]] = field(default_factory=dict)
    pairs: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 5)))
    normals: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))


def _cache_root() -> Path:
    env = os.environ.get("KEYFRAME_LFD_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "keyframe_lfd"


def _compiler() -> str | None:
    for name in (os.environ.get("CXX", ""), "c++", "g++", "clang++"):
        if name and shutil.which(name):
            return name
    return None


def _pkg_config(
    *args: str, modules: tuple[str, ...] = PKG_MODULES
) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        ["pkg-config", *args, *modules], capture_output=True, text=True, check=False
    )


def _build_flags(modules: tuple[str, ...] = PKG_MODULES) -> tuple[list[str], str | None]:
    """Compiler and linker flags for PCL, and why there are none (or None).

    From ``pkg-config`` when it knows PCL; else from the headers' usual place
    (``/usr/include/pcl-*`` and ``/usr/include/eigen3``) with PCL's libraries by name.
    """
    if shutil.which("pkg-config") is not None:
        probe = _pkg_config("--cflags", "--libs", modules=modules)
        if probe.returncode == 0:
            flags = probe.stdout.split()
            includes = [Path(a[2:]) for a in flags if a.startswith("-I")]
            if any((d / "pcl" / "features" / "vfh.h").is_file() for d in includes):
                return flags, None
    pcl = sorted(Path("/usr/include").glob("pcl-*/pcl/features/vfh.h"))
    eigen = Path("/usr/include/eigen3/Eigen/Core")
    if not pcl:
        return [], "PCL's headers (pcl/features/vfh.h) are missing (apt-get install libpcl-dev)"
    if not eigen.is_file():
        return [], "Eigen's headers are missing (apt-get install libeigen3-dev)"
    includes = [f"-I{pcl[-1].parents[2]}", f"-I{eigen.parents[1]}"]
    return includes + [f"-l{m}" for m in modules], None


def missing_toolchain() -> str | None:
    """Why the harness cannot be built here, or None if it can.

    Returns
    -------
    str or None
        A sentence naming what is missing (a C++ compiler, PCL's headers).
    """
    if _compiler() is None:
        return "no C++ compiler (c++, g++ or clang++; apt-get install g++)"
    return _build_flags()[1]


def build(cache_dir: Path | None = None) -> Path:
    """Compile the harness unless a build of the same source and flags is cached.

    Parameters
    ----------
    cache_dir : Path, optional
        Where builds are kept; defaults to ``<cache root>/pcl_vfh``.

    Returns
    -------
    Path
        The executable.

    Raises
    ------
    RuntimeError
        The toolchain is missing (see :func:`missing_toolchain`) or the compiler failed.
    """
    return _build(SOURCE, "vfh_reference", PKG_MODULES, (), cache_dir)


def build_library(cache_dir: Path | None = None) -> Path:
    """Compile the timing peer (``pcl_perception.cpp``) as a shared library, unless cached.

    Loaded with :mod:`ctypes` by ``benchmarks/bench_perception.py``, so that PCL runs in the
    benchmark's own process, side by side with the Python pipeline.

    Parameters
    ----------
    cache_dir : Path, optional
        As :func:`build`.

    Returns
    -------
    Path
        The shared library.

    Raises
    ------
    RuntimeError
        As :func:`build`.
    """
    modules = PKG_MODULES + LIBRARY_MODULES
    return _build(LIBRARY_SOURCE, "libpcl_perception.so", modules, ("-shared", "-fPIC"), cache_dir)


def _build(
    source: Path,
    name: str,
    modules: tuple[str, ...],
    extra: tuple[str, ...],
    cache_dir: Path | None,
) -> Path:
    reason = missing_toolchain()
    if reason is not None:
        raise RuntimeError(f"cannot build the PCL VFH harness: {reason}")
    cxx = _compiler()
    assert cxx is not None
    flags, _ = _build_flags(modules)
    key = hashlib.sha256(
        source.read_bytes() + " ".join([cxx, *CXXFLAGS, *extra, *flags]).encode()
    ).hexdigest()[:16]
    root = (cache_dir if cache_dir is not None else _cache_root() / "pcl_vfh") / key
    exe = root / name
    if exe.is_file():
        return exe
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError:  # an unwritable home (CI sandboxes): the system's temp directory instead
        if cache_dir is not None:
            raise
        root = Path(tempfile.gettempdir()) / "keyframe_lfd" / "pcl_vfh" / key
        exe = root / name
        if exe.is_file():
            return exe
        root.mkdir(parents=True, exist_ok=True)
    tmp = root / f"{name}.{os.getpid()}.tmp"
    cmd = [cxx, *CXXFLAGS, *extra, str(source), "-o", str(tmp), *flags]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"building the PCL VFH harness failed: {' '.join(cmd)}\n{done.stderr}")
    tmp.replace(exe)  # atomic: a concurrent build finds a whole executable or none
    return exe


def run(
    exe: Path,
    points: NDArray[np.float64],
    normals: NDArray[np.float64],
    viewpoint: NDArray[np.float64],
    pcl_normal_radius: float | None = None,
    pairs: bool = False,
) -> PCLReference:
    """Run the harness on one segment.

    Parameters
    ----------
    exe : Path
        From :func:`build`.
    points, normals : arrays, shape (N, 3)
        The segment; every normal must be finite (leave the others out before calling).
    viewpoint : array, shape (3,)
        Camera centre (used by ``VFHEstimation``'s viewpoint component and PCL's normals).
    pcl_normal_radius : float, optional
        Let PCL estimate the normals (``NormalEstimation``, radius search, metres) instead.
    pairs : bool
        Also return the pair features of every point.

    Returns
    -------
    PCLReference
    """
    points = np.ascontiguousarray(points, dtype="<f8").reshape(-1, 3)
    normals = np.ascontiguousarray(normals, dtype="<f8").reshape(-1, 3)
    if points.shape != normals.shape or not np.all(np.isfinite(normals)):
        raise ValueError("run: expected points and finite normals of one shape (N, 3)")
    blob = (
        np.array([points.shape[0]], dtype="<u8").tobytes()
        + np.hstack([points, normals]).tobytes()
        + np.asarray(viewpoint, dtype="<f8").reshape(3).tobytes()
    )
    args = []
    if pcl_normal_radius is not None:
        args += ["--pcl-normals", repr(float(pcl_normal_radius))]
    if pairs:
        args.append("--pairs")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "segment.bin"
        path.write_bytes(blob)
        done = subprocess.run(
            [str(exe), str(path), *args], capture_output=True, text=True, check=False
        )
    if done.returncode != 0:
        raise RuntimeError(f"the PCL VFH harness failed ({done.returncode}): {done.stderr}")
    return parse(done.stdout)


def parse(text: str) -> PCLReference:
    """Parse the harness's output (see ``vfh_reference.cpp``)."""
    rec: dict[str, list[str]] = {}
    hist15: dict[str, NDArray[np.float64]] = {}
    pair_rows: list[list[float]] = []
    normal_rows: list[list[float]] = []
    for line in text.splitlines():
        key, *vals = line.split()
        if key == "hist15":
            hist15[vals[0]] = np.array(vals[1:], dtype=np.float64)
        elif key == "pair":
            pair_rows.append([float(v) for v in vals[1:]])
        elif key == "normal":
            normal_rows.append([float(v) for v in vals[1:]])
        else:
            rec[key] = vals
    return PCLReference(
        pcl_version=rec["pcl_version"][0],
        centroid=np.array(rec["centroid"], dtype=np.float64),
        normal_mean=np.array(rec["normal_mean"], dtype=np.float64),
        vfh308=np.array(rec["vfh308"], dtype=np.float64),
        hist15=hist15,
        pairs=np.array(pair_rows, dtype=np.float64).reshape(-1, 5),
        normals=np.array(normal_rows, dtype=np.float64).reshape(-1, 3),
    )


def vfh_signature_as_15(vfh308: NDArray[np.float64], mode: str = "middle") -> NDArray[np.float64]:
    """15-bin f1, f2, f3 histograms from ``VFHEstimation``'s 308-bin signature, each summing to 1.

    f1 (45 bins over [-pi, pi]) is merged three bins at a time, which is exactly 15 bins over
    [-pi, pi]. For f2 and f3, which PCL 1.13 bins over [-pi, pi] although they lie in [-1, 1]:

    - ``mode="middle"`` takes their 15 bins 15-29 (the only ones a cosine can reach: bins of
      width 2 pi / 45 over [-1.047, 1.047], close to but not the 15 bins over [-1, 1]);
    - ``mode="merge"`` merges them three at a time like f1 (bins 5-9 of 15 only).

    Parameters
    ----------
    vfh308 : array, shape (308,)
    mode : {"middle", "merge"}

    Returns
    -------
    array, shape (45,)
    """
    v = np.asarray(vfh308, dtype=np.float64)
    f1, f2, f3 = (v[45 * k : 45 * (k + 1)] for k in range(3))
    out = [f1.reshape(N_BINS, 3).sum(axis=1)]
    for f in (f2, f3):
        if mode == "middle":
            if f[:15].any() or f[30:].any():
                raise ValueError("vfh_signature_as_15: f2/f3 outside bins 15-29")
            out.append(f[15:30].copy())
        elif mode == "merge":
            out.append(f.reshape(N_BINS, 3).sum(axis=1))
        else:
            raise ValueError(f"vfh_signature_as_15: unknown mode {mode!r}")
    return np.concatenate([h / h.sum() for h in out])


def l1_per_histogram(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """L1 distances of the f1, f2, f3 parts of two 45-bin features, shape (3,)."""
    d = np.abs(np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64))
    return d.reshape(3, N_BINS).sum(axis=1)


if __name__ == "__main__":  # pragma: no cover - manual check
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(200, 3))
    nrm = rng.normal(size=(200, 3)) + [0.0, 0.0, 2.0]
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    ref = run(build(), pts, nrm, np.array([0.0, 0.0, 3.0]))
    print(ref.pcl_version, ref.centroid, ref.normal_mean)
    for name, h in ref.hist15.items():
        print(name, np.round(h, 3))
