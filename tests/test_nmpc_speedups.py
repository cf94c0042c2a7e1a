"""The NMPC's compiled real-time iteration linked against an HPIPM built for the CPU
(``$ROVCTL_HPIPM_PREFIX``, ``rovctl.vessel.codegen.compile_with_solver``; docs/nmpc.md §4).

References: the Python path of the same controller (the same Functions called one by one, the QP through
CasADi's runtime interface and the HPIPM/BLASFEO of CasADi's wheel), and the wheel's own headers, which a
prefix must reproduce byte for byte.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from rovctl.control.nmpc import NMPCConfig
from rovctl.vessel.codegen import compile_with_solver
from test_nmpc_compiled import _closed_loop

WHEEL_INCLUDE = Path(ca.__file__).resolve().parent / "include"
PREFIX = os.environ.get("ROVCTL_HPIPM_PREFIX")


def _tiny_qp() -> ca.Function:
    """min x² + y² + x  s.t.  x + y = 1 (a one-stage OCP QP; never compiled here: the prefix is refused first)."""
    H, A = ca.DM([[2.0, 0.0], [0.0, 2.0]]), ca.DM([[1.0, 1.0]])
    qp = ca.conic("q", "hpipm", {"h": H.sparsity(), "a": A.sparsity()},
                  {"N": 0, "nx": [2], "nu": [0], "ng": [1], "error_on_fail": False})
    g = ca.MX.sym("g", 2)
    sol = qp(h=H, g=g, a=A, lba=1.0, uba=1.0, lbx=-10.0, ubx=10.0)
    return ca.Function("qp_tiny", [g], [sol["x"], sol["cost"], sol["lam_x"], sol["lam_a"]])


def _fake_prefix(root: Path, target: str) -> Path:
    """A prefix with the wheel's hpipm_*/blasfeo_* headers, ``target`` as its blasfeo_target.h, and empty archives."""
    (root / "include").mkdir(parents=True)
    (root / "lib").mkdir()
    for h in WHEEL_INCLUDE.glob("*.h"):
        if h.name.startswith(("hpipm_", "blasfeo_")):
            shutil.copy(h, root / "include" / h.name)
    (root / "include" / "blasfeo_target.h").write_text(target)
    for lib in ("hpipm", "blasfeo"):
        (root / "lib" / f"lib{lib}.a").write_bytes(b"")
    return root


def test_a_prefix_whose_hpipm_headers_differ_from_the_wheels_is_refused(tmp_path, monkeypatch):
    """CasADi's generated code lays out HPIPM's structs from the wheel's headers: another HPIPM version would
    read its options from the wrong offsets, so a prefix with one header changed is a RuntimeError naming it."""
    prefix = _fake_prefix(tmp_path / "p", "#define TARGET_GENERIC\n")
    header = prefix / "include" / "hpipm_d_ocp_qp_ipm.h"
    header.write_text(header.read_text() + "\n/* another version */\n")
    monkeypatch.setenv("ROVCTL_HPIPM_PREFIX", str(prefix))
    with pytest.raises(RuntimeError, match="hpipm_d_ocp_qp_ipm.h"):
        compile_with_solver(_tiny_qp(), "hpipm")


def test_a_prefix_whose_blasfeo_needs_an_instruction_set_this_cpu_lacks_is_refused(tmp_path, monkeypatch):
    """A BLASFEO built for a target the CPU cannot run would die of SIGILL inside the first solve; the feature
    its blasfeo_target.h asks for (here one no CPU has) is checked against /proc/cpuinfo first."""
    prefix = _fake_prefix(tmp_path / "p", "#define TARGET_X64_INTEL_HASWELL\n#define TARGET_NEED_FEATURE_NOSUCHISA\n")
    monkeypatch.setenv("ROVCTL_HPIPM_PREFIX", str(prefix))
    with pytest.raises(RuntimeError, match="NOSUCHISA"):
        compile_with_solver(_tiny_qp(), "hpipm")


@pytest.mark.skipif(not PREFIX, reason="no HPIPM built for the CPU: set ROVCTL_HPIPM_PREFIX (docs/nmpc.md §4)")
def test_the_rti_linked_against_a_tuned_hpipm_equals_the_python_path(model):
    """The same QP, the same HPIPM iterates: only BLASFEO's kernels differ (AVX2/FMA against plain C), i.e. the
    rounding of every product. Over a closed loop in which d̂ converges to a 40 N force the commands and d̂ agree
    with the Python path (``compile = false``: CasADi's virtual machine for the preparation, CasADi's interface
    and the wheel's HPIPM for the QP) to 1e-9 of the largest, as the wheel-linked call does in
    tests/test_nmpc_compiled.py: rounding differences of 1e-16 carried through HPIPM's few iterations (measured
    1.7e-13 here; on 1 386 logged survey QPs the steps differed by at most 5.4e-9 of the step, and the survey's
    metrics agree to 12 digits, docs/nmpc.md §4). A kernel that computed anything else would be off by far
    more. N = 3 keeps the generated C small (gcc on a cold cache is most of the test)."""
    cfg = NMPCConfig(compile=True, rate_limit=None, N=3, qp_solver="hpipm")
    U_c, D_c, ctrl_c = _closed_loop(model, cfg)
    assert ctrl_c._fused is not None and ctrl_c.info["status"] == "hpipm: compiled"
    U_p, D_p, ctrl_p = _closed_loop(model, cfg.replace(compile=False))
    assert ctrl_p._fused is None
    np.testing.assert_allclose(U_c, U_p, rtol=0, atol=1e-9 * np.abs(U_p).max())
    np.testing.assert_allclose(D_c, D_p, rtol=0, atol=1e-9 * np.abs(D_p).max())
    assert abs(D_p[-1, 0]) > 10.0  # the estimator did work in this loop (d̂_X on its way to 40 N)
