"""The ``flexmech`` model commands: output formats and one-line errors with exit code 2."""

import csv
import json
import os
import subprocess
import sys

import numpy as np
import pytest
import scipy.io

from flexmech_ros.core.experiments import COLUMNS
from flexmech_ros.core.mechanism import config_dir

SCENARIOS = os.path.join(config_dir(), "scenarios")


def flexmech(*args):
    return subprocess.run([sys.executable, "-m", "flexmech_ros.cli.main", *args], capture_output=True,
                          text=True, timeout=300)


def test_modes_json():
    r = flexmech("modes", "--q", "0.0", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert set(out) >= {"q", "clamped", "elements", "frequencies_hz"}
    f = out["frequencies_hz"]
    assert len(f) >= 6 and f == sorted(f) and f[0] > 1.0, f
    assert out["elements"] == [1, 2, 2]


def test_modes_clamped_with_shapes_and_mesh():
    r = flexmech("modes", "--q", "0.78", "--clamp-crank", "--elements", "2,2,2", "--shapes", "--json")
    out = json.loads(r.stdout)
    assert out["clamped"] is True and out["elements"] == [2, 2, 2]
    assert len(out["shapes"]) == len(out["frequencies_hz"]) and len(out["shapes"][0]) == len(out["coordinates"])


@pytest.mark.parametrize("suffix", [".npz", ".mat"])
def test_linearize_writes_state_space(tmp_path, suffix):
    path = tmp_path / f"model{suffix}"
    r = flexmech("linearize", "--q", "0.78", "--gravity", "--out", str(path))
    assert r.returncode == 0, r.stderr
    data = dict(np.load(path)) if suffix == ".npz" else scipy.io.loadmat(path)
    F, G, H, D = (np.asarray(data[k]) for k in "FGHD")
    assert F.shape == (32, 32) and G.shape == (32, 1) and H.shape[1] == 32 and D.shape == (H.shape[0], 1)
    assert float(np.ravel(data["tau_e"])[0]) == pytest.approx(0.63789, rel=1e-4)
    names = [str(s).strip() for s in np.ravel(data["output_names"])]
    assert "shaft_angle" in names and "s_x(7)" in names


def test_simulate_keeps_its_tables_and_a_second_run_is_the_first_to_the_bit(tmp_path):
    """``simulate`` stores the table nodes it filled (only those) and a repeated run reads them:
    the same CSV byte for byte, whether a step's cells were filled during it or read (a step
    that fills cells runs in Python, then compiled again), and nothing computed the second time."""
    import os

    env = dict(os.environ, FLEXMECH_CACHE_DIR=str(tmp_path / "cache"))
    runs = []
    for name in ("cold.csv", "kept.csv"):
        r = subprocess.run([sys.executable, "-m", "flexmech_ros.cli.main", "simulate", "--experiment", "E1",
                            "--t-end", "1", "--elements", "8,8,8", "--out", str(tmp_path / name)],
                           capture_output=True, text=True, timeout=300, env=env)
        assert r.returncode == 0, r.stderr
        runs.append((tmp_path / name).read_bytes())
        entries = os.listdir(tmp_path / "cache")
    assert runs[0] == runs[1]
    assert len(entries) == 1, entries                  # one case, its entry replaced in place
    size = sum(os.path.getsize(os.path.join(tmp_path / "cache", entries[0], f))
               for f in os.listdir(tmp_path / "cache" / entries[0]))
    assert size < 5e6, size                            # the filled nodes, not the whole grid


def test_kept_tables_fill_only_what_they_lack(tmp_path, monkeypatch):
    from flexmech_ros.core import cache
    from flexmech_ros.core.dynamics import FlexibleModel
    from flexmech_ros.core.mechanism import load_mechanism
    from flexmech_ros.core.tables import TermTable

    monkeypatch.setenv("FLEXMECH_CACHE_DIR", str(tmp_path))
    model = FlexibleModel(load_mechanism(None))
    key = cache.cache_key("test-kept", 1)
    first = TermTable(model)
    with cache.kept_tables(key, (first,)):
        a = first.at(0.31)
    computed = []
    second = TermTable(model)
    monkeypatch.setattr(second, "_compute", lambda q: computed.append(q) or TermTable._compute(second, q))
    with cache.kept_tables(key, (second,)):
        b = second.at(0.31)                            # its cell: read
        assert computed == []
        second.at(1.5)                                 # another: filled now
        assert len(computed) == 2
    np.testing.assert_array_equal(a.Minv, b.Minv)
    third = TermTable(model)
    with cache.kept_tables(key, (third,)):
        assert len(third) == len(second) > len(first)  # the entry grew with the second run


def test_simulate_writes_the_spec_columns(tmp_path):
    path = tmp_path / "run.csv"
    r = flexmech("simulate", "--experiment", "E3", "--t-end", "0.3", "--out", str(path))
    assert r.returncode == 0, r.stderr
    with open(path) as fh:
        rows = list(csv.reader(fh))
    assert tuple(rows[0]) == COLUMNS
    data = np.array(rows[1:], dtype=float)
    assert data.shape == (301, len(COLUMNS))
    np.testing.assert_allclose(np.diff(data[:, 0]), 1e-3, rtol=1e-9, err_msg="1 ms rows")
    assert np.isfinite(data).all()


@pytest.mark.parametrize("args, message", [
    (["simulate", "--experiment", "E9", "--out", "x.csv"], "unknown experiment 'E9'"),
    (["modes", "--q", "3.0"], "cannot be assembled"),
    (["modes", "--q", "nan"], "--q must be finite"),
    (["modes", "--elements", "1,0,2"], "--elements must be integers >= 1"),
    (["modes", "--config", "/nonexistent.yaml"], "cannot read mechanism config"),
    (["linearize", "--q", "0", "--out", "model.txt"], "must end in .npz or .mat"),
    (["simulate", "--experiment", "E1", "--dt", "0.0007", "--out", "x.csv"], "must divide the output period"),
    # the test bench sets these itself: an outside trial's --set lockstep=true ran in real time
    (["test-controller", "--scenario", os.path.join(SCENARIOS, "step.yaml"), "--controller", "true",
      "--out", "o", "--set", "lockstep=true"], "plant parameter lockstep (--set): the test bench sets "
     "it (its --lockstep option)"),
], ids=["experiment", "assembly", "nan", "elements", "config", "suffix", "dt", "bench-parameter"])
def test_bad_input_is_one_line_and_exit_2(tmp_path, args, message):
    r = subprocess.run([sys.executable, "-m", "flexmech_ros.cli.main", *args], capture_output=True,
                       text=True, cwd=tmp_path, timeout=120)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], r.stderr
    assert "Traceback" not in r.stderr


def test_bench_json_keys():
    r = flexmech("bench", "--json", "--steps", "200", "--max-elements", "2", "--startup-meshes", "1,1,1")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    s = out["startup"]["1,1,1"]
    assert s["cached_s"] < s["cold_s"] and out["rss_mb"]["1,1,1"] > 50, s
    for key in ("nonlinear", "linear"):
        assert set(out[key]) >= {"dt", "step_us_p50", "step_us_p99", "rtf"}
        assert out[key]["rtf"] > 0
    assert [s["elements"] for s in out["scaling"]] == [[1, 1, 1], [2, 2, 2]]


@pytest.mark.parametrize("old,new,key", [
    ("elements: 1}", "elemnts: 1}", "elemnts"),
    ("damping: {alpha: 0.0", "damping: {alpah: 0.0", "alpah"),
    ("gravity: {enabled: false", "gravity: {enabeld: false", "enabeld"),
], ids=["links", "damping", "gravity"])
def test_unknown_yaml_key_is_named_with_exit_2(tmp_path, old, new, key):
    from flexmech_ros.core.mechanism import default_config_path

    with open(default_config_path(), encoding="utf-8") as fh:
        text = fh.read()
    assert old in text
    bad = tmp_path / "bad.yaml"
    bad.write_text(text.replace(old, new, 1))
    before = bad.read_text()
    r = flexmech("modes", "--config", str(bad))
    assert r.returncode == 2, r.stdout + r.stderr
    assert f"unknown key '{key}'" in r.stderr and "allowed:" in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert bad.read_text() == before


def test_simulate_any_mechanism_from_an_input_table(tmp_path):
    from flexmech_ros.core.mechanism import config_dir

    table = tmp_path / "in.csv"
    table.write_text("t,tau\n0,0.02\n0.2505,-0.02\n0.5,0\n")      # 0.2505: inside a 1 ms step
    out = tmp_path / "run.csv"
    r = flexmech("simulate", "--inputs", str(table), "--config",
                 f"{config_dir()}/single_link.yaml", "--t-end", "1.0", "--energy", "--out", str(out))
    assert r.returncode == 0, r.stderr
    d = np.genfromtxt(out, delimiter=",", names=True)
    names = d.dtype.names
    assert names[:5] == ("t", "hub_joint", "hub_joint_rate", "tau", "q_q"), names
    assert {"node9_s_y", "kinetic", "elastic", "potential", "total"} <= set(names)
    t, tau = d["t"], d["tau"]
    assert np.all(tau[t < 0.2505] == 0.02) and np.all(tau[(t >= 0.251) & (t < 0.5)] == -0.02)
    # After the table's last row (zero torque) the undamped link keeps its energy.
    after = t >= 0.5
    total = d["total"]
    assert np.ptp(total[after]) < 1e-3 * total[after].mean(), "energy constant without input"
    assert d["hub_joint"][-1] > 0.0


@pytest.mark.parametrize("text,message", [
    ("t,torque\n0,1\n", "expected exactly ['t', 'tau']"),
    ("t,tau\n0.1,1\n", "must start at 0"),
    ("t,tau\n0,1\n0,2\n", "increase strictly"),
    ("t,tau\n0,abc\n", "row 2"),
], ids=["column", "start", "order", "number"])
def test_simulate_rejects_a_bad_input_table(tmp_path, text, message):
    table = tmp_path / "in.csv"
    table.write_text(text)
    r = flexmech("simulate", "--inputs", str(table), "--t-end", "0.1", "--out", str(tmp_path / "o.csv"))
    assert r.returncode == 2 and message in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not (tmp_path / "o.csv").exists()
