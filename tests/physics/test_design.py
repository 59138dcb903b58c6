"""Omega of eq. (5): the fast exact search against brute force; grid search; Table II; the
strain-state figure."""

from __future__ import annotations

import concurrent.futures as cf

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hallnb.errors import InputError
from hallnb.physics import design, plot
from hallnb.physics.magnetics import PAPER_LAYOUT, field_at_sensor
from hallnb.physics.omega import omega, omega_bruteforce
from tests.conftest import MACHINE, ROUND_OFF

REL = 1e-9  # "exact": omega equals brute force to this relative tolerance


def _agree(B, xi, **kw):
    want = omega_bruteforce(B, xi, chunk=37)
    got = omega(B, xi, **kw)
    assert got == pytest.approx(want, rel=REL, abs=0.0)
    return got


def _make(kind: str, n: int, rng: np.random.Generator):
    if kind == "random":
        xi = rng.normal(size=(n, 3))
        B = rng.normal(size=(n, 3))
    elif kind == "smooth":
        xi = rng.uniform(-30, 30, size=(n, 3))
        B = np.tanh(xi @ rng.normal(size=(3, 3)) / 30) + 0.01 * np.sin(xi)
    elif kind == "nonsmooth":
        xi = rng.uniform(-1, 1, size=(n, 3))
        B = np.abs(xi) + 0.3 * np.sign(xi[:, ::-1])
    elif kind == "tied":  # many duplicate strains and equal fields
        xi = rng.integers(0, 3, size=(n, 3)).astype(float)
        B = rng.integers(0, 2, size=(n, 3)).astype(float)
    elif kind == "clustered":
        centres = rng.normal(size=(4, 3)) * 10
        xi = centres[rng.integers(0, 4, n)] + 1e-6 * rng.normal(size=(n, 3))
        B = xi @ rng.normal(size=(3, 3)) + 1e-7 * rng.normal(size=(n, 3))
    elif kind == "singular":  # rank-1 map plus tiny noise: Omega near zero
        xi = rng.uniform(-1, 1, size=(n, 3))
        B = np.outer(xi @ [1.0, 2.0, -1.0], [0.3, 0.1, 0.2]) + 1e-9 * rng.normal(size=(n, 3))
    elif kind == "grid":
        g = np.linspace(-1, 1, max(2, round(n ** (1 / 3))))
        xi = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
        B = xi @ np.diag([3.0, 1.0, 0.2]) + 0.05 * xi**2
    else:
        raise AssertionError(kind)
    return B, xi


KINDS = ["random", "smooth", "nonsmooth", "tied", "clustered", "singular", "grid"]


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    kind=st.sampled_from(KINDS),
    n=st.integers(2, 260),
    seed=st.integers(0, 2**32 - 1),
    leaf=st.sampled_from([2, 3, 8]),
)
def test_omega_equals_bruteforce_fuzz(kind, n, seed, leaf):
    B, xi = _make(kind, n, np.random.default_rng(seed))
    try:
        want = omega_bruteforce(B, xi)
    except InputError:
        with pytest.raises(InputError, match="same strain"):
            omega(B, xi, leaf_size=leaf)
        return
    assert omega(B, xi, leaf_size=leaf) == pytest.approx(want, rel=REL, abs=0.0)


@pytest.mark.parametrize("n", [2, 3, 9, 100, 1000])
def test_omega_seeded_sizes(n, rng):
    for kind in KINDS:
        B, xi = _make(kind, n, rng)
        if kind == "tied" and n <= 3:
            continue
        _agree(B, xi)


def test_omega_n2_is_the_single_ratio():
    B = np.array([[0.0, 0.0, 0.0], [3.0, 4.0, 0.0]])
    xi = np.array([[1.0, 1.0, 1.0], [1.0, 1.0, 3.0]])
    assert omega(B, xi) == pytest.approx(2.5, rel=MACHINE)
    assert omega_bruteforce(B, xi) == pytest.approx(2.5, rel=MACHINE)


def test_duplicate_strains_are_skipped():
    xi = np.array([[0.0, 0, 0], [0.0, 0, 0], [1.0, 0, 0]])
    B = np.array([[0.0, 0, 0], [5.0, 0, 0], [2.0, 0, 0]])  # the duplicate pair would be inf
    # pairs left: (0, 2) ratio 2, (1, 2) ratio 3
    assert omega(B, xi) == pytest.approx(2.0)
    assert omega_bruteforce(B, xi) == pytest.approx(2.0)
    with pytest.raises(InputError, match="same strain"):
        omega(B[:2], xi[:2])
    with pytest.raises(InputError, match="same strain"):
        omega(np.ones((50, 3)), np.zeros((50, 3)))


def test_omega_equal_fields_give_zero(rng):
    xi = rng.normal(size=(40, 3))
    B = rng.normal(size=(40, 3))
    B[17] = B[3]
    assert omega(B, xi) == 0.0


@pytest.mark.parametrize(
    "B, xi, match",
    [
        (np.zeros((1, 3)), np.zeros((1, 3)), "at least 2"),
        (np.zeros((3, 3)), np.zeros((4, 3)), "as many"),
        (np.zeros(3), np.zeros(3), "shape"),
        (np.full((3, 3), np.nan), np.zeros((3, 3)), "finite"),
    ],
)
def test_omega_bad_input(B, xi, match):
    with pytest.raises(InputError, match=match):
        omega(B, xi)


def test_omega_on_the_layouts_matches_bruteforce():
    q = design.strain_grid(13)
    for lay in (PAPER_LAYOUT, PAPER_LAYOUT.with_(theta=np.deg2rad(10.0))):
        _agree(field_at_sensor(lay, q), q)


def test_grid_search_with_threads_and_default_pool():
    kw = dict(h_mm=[1.5, 3.0], d_mm=[4.0], theta_deg=[10.0, 90.0], n_per_axis=5, progress=False)
    with cf.ThreadPoolExecutor(2) as ex:
        df = design.grid_search(**kw, executor=ex, batch=1)
    assert list(df.columns[:4]) == ["h_mm", "d_mm", "theta_deg", "omega_uT_per_rad_m"]
    assert len(df) == 4
    q = design.strain_grid(5)
    row = df.iloc[-1]
    lay = design.INTERPRETATIONS[0].layout(row.h_mm, row.d_mm, row.theta_deg)
    assert row.omega_uT_per_rad_m == pytest.approx(design.omega_of_layout(lay, q) * 1e6)
    df2 = design.grid_search(**kw)  # the default process pool
    assert np.allclose(df2["omega_uT_per_rad_m"], df["omega_uT_per_rad_m"])


def test_grid_search_reports_unbuildable_designs():
    df = design.grid_search(
        h_mm=[0.0],
        d_mm=[1.0],
        theta_deg=[0.0],
        n_per_axis=3,
        executor=cf.ThreadPoolExecutor(1),
        progress=False,
    )
    assert np.isnan(df.omega_uT_per_rad_m[0]) and "overlaps" in df.note[0]
    with pytest.raises(InputError, match="h_mm"):
        design.grid_search(h_mm=0, progress=False)


def test_table2_has_the_ten_rows():
    df, rho = design.table2(n_per_axis=5)
    assert len(df) == 10 and list(df.row[-2:]) == ["centroid", "chosen"]
    assert df.omega_ours_uT_per_rad_m.notna().all()
    assert -1.0 <= rho <= 1.0


def test_strain_grid():
    q = design.strain_grid(3)
    assert q.shape == (27, 3) and q.min() == -30 and q.max() == 30
    with pytest.raises(InputError):
        design.strain_grid(1)


def test_cli_design_writes_a_csv(tmp_path, capsys):
    import pandas as pd

    from hallnb.face.cli import main

    out = tmp_path / "grid.csv"
    argv = ["design", "--h-count", "1", "--d-mm", "6", "--theta-count", "2", "--n-per-axis", "4"]
    assert main([*argv, "--workers", "1", "--quiet", "-o", str(out)]) == 0
    df = pd.read_csv(out)
    assert len(df) == 2 and df.omega_uT_per_rad_m.notna().all()
    assert "best feasible design" in capsys.readouterr().out
    assert main([*argv, "--interpretation", "nope", "-o", str(out)]) == 1
    assert "expected one of" in capsys.readouterr().err


@pytest.mark.parametrize("m, k", [(2, 3), (4, 1), (1, 2), (3, 6)])
def test_omega_other_dimensions(m, k, rng):
    xi = rng.uniform(-1, 1, size=(400, k))
    B = np.tanh(xi @ rng.normal(size=(k, m))) + 0.1 * rng.normal(size=(400, m))
    _agree(B, xi)
    _agree(B, xi, leaf_size=2)


def test_grid_search_marks_designs_beyond_the_sensor_range_infeasible():
    # the box corner (1.5, 4, 90) puts far more than 50 mT on the sensor; (1.8, 6, 65) is
    # the simulated rig's layout, inside the range with its tolerances
    df = design.grid_search(
        h_mm=[1.5, 1.8],
        d_mm=[4.0, 6.0],
        theta_deg=[65.0, 90.0],
        n_per_axis=5,
        executor=cf.ThreadPoolExecutor(1),
        progress=False,
    )
    interp = design.INTERPRETATIONS[0]
    for row in df.itertuples():
        worst = design.worst_case_peak_field(
            interp.layout(row.h_mm, row.d_mm, row.theta_deg), n_per_axis=5
        )
        assert row.worst_case_peak_mT == pytest.approx(worst * 1e3)
        assert row.feasible == (worst < 50e-3)
        assert np.isnan(row.rank) != row.feasible
        if not row.feasible:
            assert "beyond the sensor's 50 mT range" in row.note
    assert df.feasible.any() and not df.feasible.all()
    ok = df[df.feasible].sort_values("omega_uT_per_rad_m", ascending=False)
    assert ok["rank"].tolist() == list(range(1, len(ok) + 1))
    best = design.best_feasible(df)
    assert best is not None and best.feasible and best["rank"] == 1
    assert best.omega_uT_per_rad_m < df.omega_uT_per_rad_m.max()  # the raw optimum is not
    assert design.best_feasible(df[~df.feasible]) is None


def test_design_cli_counts_and_values(tmp_path, capsys):
    import pandas as pd

    from hallnb.face.cli import main

    out = tmp_path / "g.csv"
    common = ["--n-per-axis", "3", "--workers", "1", "--quiet", "--force", "-o", str(out)]
    assert main(["design", "--h-count", "1", "--d-mm", "6.0", "--theta-deg", "65", *common]) == 0
    df = pd.read_csv(out)
    assert df.h_mm.tolist() == [2.25] and df.d_mm.tolist() == [6.0]  # a count, the middle
    assert "best feasible design" in capsys.readouterr().out
    assert main(["design", "--h-mm", "1.5", "--d-mm", "4", "--theta-deg", "90", *common]) == 1
    said = capsys.readouterr().out
    assert "1 infeasible" in said and "no feasible design" in said
    with pytest.raises(SystemExit) as exc:  # refused by the argument parser
        main(["design", "--h-count", "0", *common])
    assert exc.value.code == 2
    assert "--h-count: expected an integer 1 to 1000, got '0'" in capsys.readouterr().err


def test_design_cli_rejects_a_worker_count_below_one(tmp_path, capsys):
    from hallnb.face.cli import main

    out = tmp_path / "g.csv"
    argv = ["design", "--h-count", "1", "--d-count", "1", "--theta-count", "1", "--quiet"]
    with pytest.raises(SystemExit) as exc:  # refused by the argument parser
        main([*argv, "--n-per-axis", "3", "--workers", "0", "-o", str(out)])
    assert exc.value.code == 2
    assert "--workers: expected an integer 1 to 1024, got '0'" in capsys.readouterr().err
    assert not out.exists()


def _strain_state_artists(fig):
    """What a figure of plot_strain_state shows: rod points, field bars, title, limits."""
    import matplotlib.pyplot as plt

    rod = fig.findobj(lambda a: a.get_gid() == "strain-state-rod")[0]
    ax = rod.axes
    bars = [fig.findobj(lambda a, i=i: a.get_gid() == f"strain-state-B{i}")[0] for i in range(3)]
    got = {
        "rod": np.array(rod.get_data_3d()),
        "bars": np.array([b.get_height() for b in bars]),
        "title": ax.get_title(),
        "limits": np.array([ax.get_xlim(), ax.get_ylim(), ax.get_zlim()]),
    }
    plt.close(fig)
    return got


def test_update_strain_state_moves_the_figure_to_the_new_strain():
    """The live explorer of notebook 01 changes one figure in place: after the update it
    shows what a fresh figure of the new strain shows (rod, field, limits, title)."""
    import matplotlib.pyplot as plt

    from hallnb.physics.magnetics import RIG_LAYOUT

    q0, q1 = [15.0, -10.0, 20.0], [-25.0, 5.0, 0.0]
    fig = plot.plot_strain_state(RIG_LAYOUT, q0)
    before = _strain_state_artists(plot.plot_strain_state(RIG_LAYOUT, q0))
    assert plot.update_strain_state(fig, RIG_LAYOUT, q1) is fig
    moved = _strain_state_artists(fig)
    fresh = _strain_state_artists(plot.plot_strain_state(RIG_LAYOUT, q1))
    np.testing.assert_allclose(moved["rod"], fresh["rod"], rtol=0, atol=ROUND_OFF)
    np.testing.assert_allclose(moved["bars"], fresh["bars"], rtol=0, atol=ROUND_OFF)
    np.testing.assert_allclose(moved["limits"], fresh["limits"], rtol=0, atol=ROUND_OFF)
    assert moved["title"] == fresh["title"] != before["title"]
    assert not np.allclose(moved["bars"], before["bars"])
    np.testing.assert_allclose(fresh["bars"], field_at_sensor(RIG_LAYOUT, q1) * 1e3)
    other, _ = plt.subplots()
    with pytest.raises(InputError, match="expected a figure of plot_strain_state"):
        plot.update_strain_state(other, RIG_LAYOUT, q1)
    plt.close(other)


class _FakeClient:
    """What grid_search needs of a distributed.Client: its executor, and the look of one."""

    def __init__(self, ex):
        self.ex, self.asked = ex, []

    def submit(self, *a, **kw):  # a Client's futures are not concurrent.futures ones
        raise AssertionError("grid_search must use the client's executor")

    def gather(self, *a):
        raise AssertionError("grid_search must use the client's executor")

    def scheduler_info(self):
        return {}

    def get_executor(self, **kw):
        self.asked.append(kw)
        return self.ex


def test_grid_search_runs_on_a_client_through_its_executor():
    kw = dict(h_mm=[1.8], d_mm=[6.0], theta_deg=[45.0, 65.0], n_per_axis=4, progress=False)
    with cf.ThreadPoolExecutor(1) as ex:
        client = _FakeClient(ex)
        df = design.grid_search(**kw, executor=client)
        assert client.asked == [{"pure": False}]
        pd_ref = design.grid_search(**kw, executor=ex)
    np.testing.assert_array_equal(df["omega_uT_per_rad_m"], pd_ref["omega_uT_per_rad_m"])


def test_physics_imports_neither_matplotlib_nor_the_face():
    import subprocess
    import sys

    code = (
        "import sys; import hallnb.physics.design, hallnb.physics.omega; "
        "bad = [m for m in sys.modules if m.split('.')[0] in ('matplotlib', 'ipywidgets') "
        "or m.startswith('hallnb.face')]; print(bad); sys.exit(bool(bad))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr


@pytest.mark.parametrize("forced", ["0", "1", ""])
def test_the_grid_search_bar_follows_the_interactive_switch(monkeypatch, forced):
    """hallnb.progress (what the stages use) decides as hallnb.face.interactive does."""
    from tqdm import tqdm

    from hallnb import progress as prog
    from hallnb.face import interactive

    monkeypatch.setenv("HALLNB_INTERACTIVE", forced)
    assert prog.is_interactive() == interactive.is_interactive() == (forced == "1")
    if forced != "1":
        with prog.progress(total=3, disable=True) as bar:
            assert type(bar) is tqdm
