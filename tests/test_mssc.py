"""Appendix B design: the returned layers and gains satisfy (B.3)-(B.9); infeasible requests say what to change."""
import subprocess
import sys

import pytest

from shiftbench.dbc import contract
from shiftbench.tcu.mssc import MsscInfeasible, design, max_loop_time, min_layers
from shiftbench.tools.cli import main

B = [(300.0, 60.0, 40.0), (5.0, 6.0, 4.0)]
C = [0.1, 0.3]
G = [1791.6]


def test_design_satisfies_the_appendix_b_conditions():
    dt = contract().loop_time
    d = design(dt, B, C, G, 60.0)
    Bs = [sum(b) for b in B]
    for i in range(2):
        coupling = G[i] * d.delta[i + 1] if i == 0 else 0.0
        assert d.delta[i] / dt > (Bs[i] + coupling) / (1 - C[i])                          # (B.3)
        lo = (Bs[i] + coupling) / (1 - C[i])
        hi = (2 * d.delta[i] / dt - Bs[i] - coupling) / (1 + C[i])
        assert lo < d.k[i] < hi                                                             # (B.4)/(B.6)
        assert d.k[i] / d.delta[i] <= 1 / dt                                                # (B.9), sat slope 1/delta
        assert d.delta[i] > d.delta_min[i]


def test_infeasible_regulation_bound_names_both_remedies():
    dt = contract().loop_time
    need = min_layers(dt, B, C, G)[0]
    with pytest.raises(MsscInfeasible, match="need delta_1 >") as info:
        design(dt, B, C, G, 0.5 * need)
    dt_max = max_loop_time(B, C, G, 0.5 * need)
    assert dt_max < dt
    assert f"{need:.6g}" in str(info.value) and f"{dt_max:.6g}" in str(info.value)
    # at the reported loop time the bound is just achievable
    assert min_layers(dt_max * 0.999, B, C, G)[0] < 0.5 * need < min_layers(dt_max * 1.001, B, C, G)[0]
    design(dt_max * 0.99, B, C, G, 0.5 * need)


def test_assumption_a_is_checked():
    with pytest.raises(MsscInfeasible, match="C_2"):
        design(contract().loop_time, B, [0.1, 1.0], G, 60.0)


def test_cli_prints_the_design_and_fails_with_one_line(capsys):
    args = ["mssc-design", "--bounds", "300,60,40", "--bounds", "5,6,4", "--C", "0.1", "--C", "0.3", "--g", "1791.6"]
    assert main(args + ["--delta-1", "60"]) == 0
    assert "surface 2" in capsys.readouterr().out
    assert main(args + ["--delta-1", "1"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not achievable" in err[0]
    assert main(args[:5] + ["--C", "0.1", "--delta-1", "60"]) == 2   # two surfaces, one C
    assert "need 2 --C" in capsys.readouterr().err


def test_cli_runs_as_a_console_script():
    out = subprocess.run([sys.executable, "-m", "shiftbench.tools.cli", "mssc-design", "--bounds", "1,2,3",
                          "--C", "0.2", "--delta-1", "1", "--json"], capture_output=True, text=True)
    assert out.returncode == 0 and '"k"' in out.stdout
