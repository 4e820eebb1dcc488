import os
import platform
import shutil
import subprocess

from ..errors import EngineNotFound
from ..launch import find_liggghts, liggghts_version
from ..machine_check import cpu_ticks, machine_check, steal_pct, summary

HELP = "report what this machine can run: LIGGGHTS, MPI, OpenMP styles, numba threading"


def add_arguments(p):
    pass


def liggghts_styles(exe: str) -> str:
    return subprocess.run([exe, "-log", "none", "-h"], capture_output=True, text=True, timeout=60).stdout


def main(args) -> int:
    ok = True
    print(f"machine          {platform.node()} {platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}")
    try:
        exe = find_liggghts()
        print(f"liggghts         {exe}: {liggghts_version()}")
        styles = liggghts_styles(exe)
        omp = "gran/omp" in styles or "/omp" in styles.split("* Pair styles:")[-1].split("*")[0]
        print("openmp styles    " + ("present" if omp else
              "none: this LIGGGHTS build has no OpenMP granular styles (only LIGGGHTS-PFM has them); "
              "scale LIGGGHTS with MPI ranks"))
    except EngineNotFound as err:
        ok = False
        print(f"liggghts         MISSING: {err}")
    mpirun = shutil.which("mpirun")
    if mpirun:
        v = subprocess.run([mpirun, "--version"], capture_output=True, text=True).stdout.splitlines()
        print(f"mpirun           {mpirun}: {v[0] if v else '?'}")
    else:
        ok = False
        print("mpirun           MISSING: apt-get install -y openmpi-bin")
    try:
        import numba

        layers = []
        for layer, mod in (("omp", "numba.np.ufunc.omppool"), ("tbb", "numba.np.ufunc.tbbpool"),
                           ("workqueue", "numba.np.ufunc.workqueue")):
            try:
                __import__(mod)
                layers.append(layer)
            except Exception:
                pass
        print(f"numba            {numba.__version__}, threading layers available: {', '.join(layers) or 'none'}")
    except ImportError:
        ok = False
        print("numba            MISSING")
    try:  # informational: runs and reports need no pictures, so this does not change the status
        from ..pictures import offscreen_backend

        print(f"pictures         off-screen {offscreen_backend()}")
    except Exception as err:
        print(f"pictures         unavailable ({err}); `lgh render RUN_DIR` needs Mesa EGL "
              "(libegl1 libegl-mesa0) or OSMesa (libosmesa6)")
    # informational: how many cores the machine gives right now (wrapper.machine_check)
    cores = os.cpu_count() or 1
    check = machine_check([cores])
    if cores > 1:
        print(f"cores free now   {summary(check)} (n copies of a fixed "
              "loop at once against one alone: the ceiling of any speedup measured now)")
    print(f"one core now     {1e3 * check.loop_s[check.workers == 1].iloc[0]:.0f} ms for one copy of "
          "that loop (machine_loop_s in lgh scaling and lgh bench: on the same machine a larger "
          "figure is a slower machine)")
    ticks = cpu_ticks()
    if ticks is not None:
        print(f"steal since boot {steal_pct((0, 0), ticks):.2f} % (the hypervisor running other "
              "guests on these cores; lgh scaling and lgh bench record it per run)")
    chrome = shutil.which("chromium") or shutil.which("chromium-browser")
    print(f"chromium         {chrome or 'missing (only the report screenshot test needs it: make engine)'}")
    print("status           " + ("ok" if ok else "incomplete"))
    return 0 if ok else 1
