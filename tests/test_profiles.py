"""Run profiles: file lookup, validation (unknown keys, injection-safe strings), node layout, CLI."""
from __future__ import annotations

import subprocess
import textwrap

import pytest

from helpers import lgh_command
from wrapper.errors import ProfileError
from wrapper.profiles import LocalProfile, SlurmProfile, get_profile, load_profiles


def write(tmp_path, text, name="profiles.toml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


GOOD = """\
[profiles.ws]
kind = "local"
np = 4
bind_to = "core"
map_by = "ppr:2:socket"

[profiles.cluster]
kind = "slurm"
partition = "compute"
nodes = 2
ntasks_per_node = 32
time = "1-02:00:00"
account = "dem-lab"
modules = ["openmpi/4.1.5-gcc-12", "LIGGGHTS/3.8.0+foss"]
extra_sbatch = ["--mem-per-cpu=2G", "--mail-user=me@example.org"]
env = { OMP_NUM_THREADS = "1" }
"""


@pytest.fixture(autouse=True)
def no_user_profiles(monkeypatch, tmp_path):
    # Never read the real user's ~/.config/lgh/profiles.toml from a test.
    monkeypatch.delenv("LGH_PROFILES", raising=False)
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "xdg"))


def test_builtin_local_without_file():
    profiles = load_profiles()
    assert profiles == {"local": LocalProfile(kind="local")}
    assert profiles["local"].np == 1 and profiles["local"].mpirun_args() == ()


def test_explicit_file_and_fields(tmp_path):
    profiles = load_profiles(write(tmp_path, GOOD))
    assert set(profiles) == {"local", "ws", "cluster"}
    ws = profiles["ws"]
    assert ws.mpirun_args() == ("--bind-to", "core", "--map-by", "ppr:2:socket")
    c = profiles["cluster"]
    assert isinstance(c, SlurmProfile) and c.default_np() == 64 and c.launcher == "mpirun"


def test_lookup_order(tmp_path, monkeypatch):
    xdg = tmp_path / "xdg" / "lgh"
    xdg.mkdir(parents=True)
    (xdg / "profiles.toml").write_text('[profiles.fromxdg]\nkind = "local"\n')
    assert "fromxdg" in load_profiles()
    env_file = write(tmp_path, '[profiles.fromenv]\nkind = "local"\n', "env.toml")
    monkeypatch.setenv("LGH_PROFILES", str(env_file))
    assert "fromenv" in load_profiles() and "fromxdg" not in load_profiles()
    arg_file = write(tmp_path, '[profiles.fromarg]\nkind = "local"\n', "arg.toml")
    assert set(load_profiles(arg_file)) == {"local", "fromarg"}


def test_user_file_may_redefine_local(tmp_path):
    p = write(tmp_path, '[profiles.local]\nkind = "local"\nnp = 2\nbind_to = "none"\n')
    assert get_profile("local", p).np == 2


def test_missing_explicit_file_is_an_error(tmp_path, monkeypatch):
    with pytest.raises(ProfileError, match="no such profiles file"):
        load_profiles(tmp_path / "nope.toml")
    monkeypatch.setenv("LGH_PROFILES", str(tmp_path / "nope.toml"))
    with pytest.raises(ProfileError, match="no such profiles file"):
        load_profiles()


def test_unknown_profile_names_the_choices(tmp_path):
    with pytest.raises(ProfileError, match=r"no profile named 'gpu' \(have: cluster, local, ws\)"):
        get_profile("gpu", write(tmp_path, GOOD))


@pytest.mark.parametrize("line, field, reason", [
    ('partition = "compute; rm -rf ~"', "profiles.c.partition", "may only hold"),
    ('account = "$(id)"', "profiles.c.account", "may only hold"),
    ('qos = "a b"', "profiles.c.qos", "may only hold"),
    ('modules = ["openmpi", "x`reboot`"]', "profiles.c.modules.1", "may only hold"),
    ('modules = ["-f"]', "profiles.c.modules.0", "not starting with -"),
    ('extra_sbatch = ["--mem=2G\\nrm -rf /"]', "profiles.c.extra_sbatch.0", "--key=value"),
    ('extra_sbatch = ["#SBATCH --mem=2G"]', "profiles.c.extra_sbatch.0", "--key=value"),
    ('extra_sbatch = ["--exclusive"]', "profiles.c.extra_sbatch.0", "--key=value"),
    ('extra_sbatch = ["--output=/tmp/x"]', "profiles.c.extra_sbatch", "--output is set by lgh"),
    ('extra_sbatch = ["--ntasks=4"]', "profiles.c.extra_sbatch", "use --np"),
    ('env = { "A;B" = "1" }', "profiles.c.env.A;B.[key]", "may only hold"),
    ('env = { A = "x y" }', "profiles.c.env.A", "may only hold"),
    ('liggghts = "-rf"', "profiles.c.liggghts", "not starting with -"),
    ('time = "2 hours"', "profiles.c.time", "Slurm time"),
    ('mpi_args = ["--mca", "btl tcp"]', "profiles.c.mpi_args.1", "may only hold"),
    ('partiton = "compute"', "profiles.c.partiton", "Extra inputs are not permitted"),
    ('nodes = 0', "profiles.c.nodes", "greater than or equal to 1"),
    ('launcher = "aprun"', "profiles.c.launcher", "'mpirun' or 'srun'"),
    ('srun_mpi = "pmix"', "profiles.c", "only used with launcher"),
    ('nodes = 2\nnp = 1', "profiles.c", "fewer ranks than nodes"),
    ('ntasks_per_node = 4\nnp = 8', "profiles.c", "exceeds nodes * ntasks_per_node = 4"),
])
def test_invalid_slurm_profiles_name_file_field_reason(tmp_path, line, field, reason):
    p = write(tmp_path, f'[profiles.c]\nkind = "slurm"\n{line}\n')
    with pytest.raises(ProfileError) as err:
        load_profiles(p)
    msg = str(err.value)
    assert msg.startswith(f"{p}: {field}: "), msg
    assert reason in msg, msg


@pytest.mark.parametrize("text, field, reason", [
    ('[profiles.l]\nkind = "local"\nbind_to = "cores"\n', "profiles.l.bind_to", "'core'"),
    ('[profiles.l]\nkind = "local"\nnp = 0\n', "profiles.l.np", "greater than or equal to 1"),
    ('[profiles.l]\nkind = "local"\nhostfile = "hosts.txt"\n', "profiles.l.hostfile", "no such file"),
    ('[profiles.l]\nkind = "pbs"\n', "profiles.l", "does not match any of the expected tags"),
    ('[profiles."my profile"]\nkind = "local"\n', "profiles.my profile.[key]", "may only hold"),
    ('[profile.l]\nkind = "local"\n', "profile", "Extra inputs are not permitted"),
])
def test_invalid_files(tmp_path, text, field, reason):
    p = write(tmp_path, text)
    with pytest.raises(ProfileError) as err:
        load_profiles(p)
    msg = str(err.value)
    assert msg.startswith(f"{p}: {field}"), msg
    assert reason in msg, msg


def test_not_toml(tmp_path):
    with pytest.raises(ProfileError, match="not valid TOML"):
        load_profiles(write(tmp_path, "[profiles.x\n"))


def test_hostfile_resolves_beside_the_profiles_file(tmp_path):
    (tmp_path / "hosts.txt").write_text("node1 slots=2\nnode2 slots=2\n")
    p = write(tmp_path, '[profiles.two]\nkind = "local"\nnp = 4\nhostfile = "hosts.txt"\n')
    prof = get_profile("two", p)
    assert prof.mpirun_args() == ("--hostfile", str(tmp_path / "hosts.txt"))


def test_check_np_against_layout():
    prof = SlurmProfile(kind="slurm", nodes=2, ntasks_per_node=4)
    prof.check_np(2)
    prof.check_np(8)
    with pytest.raises(ValueError, match="fewer ranks than nodes"):
        prof.check_np(1)
    with pytest.raises(ValueError, match="exceeds"):
        prof.check_np(9)


def test_cli_lists_profiles_and_reports_errors(tmp_path):
    good = write(tmp_path, GOOD)
    proc = subprocess.run([*lgh_command(), "profiles", "--profiles", str(good)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    names = [ln.split()[0] for ln in proc.stdout.splitlines() if not ln.startswith("#")]
    assert names == ["cluster", "local", "ws"]



def test_cli_reports_an_invalid_file_in_one_line(tmp_path, capsys):
    from wrapper.cli import main

    bad = write(tmp_path, '[profiles.c]\nkind = "slurm"\npartition = "a|b"\n', "bad.toml")
    assert main(["profiles", "--profiles", str(bad)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"lgh: error: {bad}: profiles.c.partition: ")


def test_docs_example_is_a_valid_profiles_file(tmp_path):
    # docs/cluster.md shows a full profiles file; it must stay loadable.
    from helpers import ROOT

    text = (ROOT / "docs" / "cluster.md").read_text()
    block = text.split("```toml\n", 1)[1].split("```", 1)[0]
    (tmp_path / "lab-hosts.txt").write_text("node1 slots=16\nnode2 slots=16\n")
    profiles = load_profiles(write(tmp_path, block))
    assert set(profiles) == {"local", "workstation", "lab", "cluster"}
    assert profiles["cluster"].default_np() == 64
    assert profiles["lab"].mpirun_args()[:2] == ("--hostfile", str(tmp_path / "lab-hosts.txt"))
