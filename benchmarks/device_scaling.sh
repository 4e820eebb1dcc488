#!/usr/bin/env bash
# The prepared 1..16 thread run of the reference solver (issue #5) for a lent
# device machine: 16 cores, Python 3.12 with numpy, numba, pandas, matplotlib and
# jinja2, but no LIGGGHTS, no network.  Two steps, one on each machine:
#
#   here (the project's VM, once):  bash benchmarks/device_scaling.sh prepare
#       makes .device/ (ignored by git): the settled bed of the scene (CASE=hopper_medium
#       by default: 24000 beads, one LIGGGHTS fill and settle, ~2 min on 1 rank here;
#       CASE=hopper_small: 3000 beads, under a minute) and the wheels of what the device's
#       Python lacks (pydantic and its parts, meshio), for CPython 3.12 on x86-64, from PyPI.
#       A bed already made by `lgh scaling` can be copied to .device/<case>_bed.dump.
#   there (one call of the device tool; estimated 6-9 min of its 15 with numba compiling cold
#   for each strategy; here, THREADS=1,2 with a warm cache, both strategies took 58 s):
#       run(command="bash benchmarks/device_scaling.sh run", carry=[".device"], timeout_s=570)
#       installs the wheels into /tmp/site and runs `lgh scaling` from that bed with
#       --engine reference --threads 1,2,4,8,16 (THREADS=... to change; STEPS=1000 timed
#       steps a run by default), the same CASE as prepared, the owner
#       strategy, then the pair strategy, each its own study, so that a run cut off by
#       the time limit keeps the first; the machine check runs before and after each study,
#       not before every round (--no-round-checks: ~12 s a round at five thread counts).
#       Why hopper_medium: split 16 ways, hopper_small's
#       3000 beads leave ~190 a thread, most of them next to another thread's (on 2 threads
#       its cut already costs it 10-15 %, benchmarks/RESULTS.md, session 19).  What comes
#       back under $OUT: machine.txt (lscpu, numba's threading layer), and per strategy
#       scaling.csv, speedup.png, report.md.
#
# Put the figures in benchmarks/RESULTS.md with the machine's name (machine.txt):
# ratios against the device's own 1-thread runs only; LIGGGHTS did not run there.
set -euo pipefail
cd "$(dirname "$0")/.."
mode=${1:-}
scene=${CASE:-hopper_medium}
bed=.device/${scene}_bed.dump

case "$mode" in
prepare)
    py=${PYTHON:-.venv/bin/python}
    mkdir -p .device/wheels
    if [ ! -s "$bed" ]; then
        "$py" - "$scene" "$bed" <<'EOF'
import shutil
import sys
from pathlib import Path
from wrapper.scaling import settled_bed
from wrapper.scene import load_scene
made = settled_bed(load_scene(f"cases/{sys.argv[1]}.toml"), Path(".device/settle"))
shutil.copy(made, sys.argv[2])
shutil.rmtree(".device/settle")
print("bed:", made)
EOF
    fi
    # the versions this project is tested with here (pip list of .venv); --no-deps: each
    # one named (numpy and rich are on the device; typing-extensions travels anyway,
    # as pydantic 2.14 wants a recent one)
    "$py" -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 \
        --implementation cp --platform manylinux_2_28_x86_64 --platform manylinux_2_17_x86_64 \
        --platform manylinux2014_x86_64 -d .device/wheels \
        pydantic==2.14.4 pydantic-core==2.50.5 annotated-types==0.8.0 \
        typing-inspection==0.4.5 typing-extensions==4.16.0 meshio==5.3.5
    ls -l .device/wheels "$bed"
    du -sh .device
    ;;
run)
    py=${PYTHON:-python3}
    out=${OUT:-runs/device}
    threads=${THREADS:-1,2,4,8,16}
    steps=${STEPS:-1000}
    mkdir -p "$out"
    [ -s "$bed" ] || { echo "device_scaling: $bed is missing: run 'bash benchmarks/device_scaling.sh prepare' here first and carry .device" >&2; exit 2; }
    if ! "$py" -c "import pydantic, meshio" 2>/dev/null; then
        "$py" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade \
            --target /tmp/site .device/wheels/*.whl
        export PYTHONPATH=/tmp/site
    fi
    export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH}
    export PYTHONUNBUFFERED=1
    {
        date -u
        uname -a
        lscpu || head -n 30 /proc/cpuinfo || true
        "$py" -c "import sys, numba, numpy, pandas; print(sys.version); print('numba', numba.__version__, 'numpy', numpy.__version__, 'pandas', pandas.__version__)"
        # the layer the solver gets (reference_solver asks numba for OpenMP at import)
        "$py" -c "import numba, reference_solver; from numba.np.ufunc.parallel import _launch_threads; _launch_threads(); print('threading layer', numba.threading_layer())" || true
    } > "$out/machine.txt" 2>&1 || true
    cat "$out/machine.txt"
    work=$(mktemp -d)  # studies of their own (lgh scaling measures every run anew in any case)
    for strategy in owner pair; do
        # a failed point makes lgh exit 1 after writing the study: keep what it wrote
        "$py" -c "import sys; from wrapper.cli import main; sys.exit(main(sys.argv[1:]))" \
            scaling "cases/$scene.toml" --engine reference --strategy "$strategy" \
            --threads "$threads" --steps "$steps" --bed "$bed" --out "$work/$strategy" \
            --no-round-checks \
            || echo "device_scaling: lgh scaling ($strategy) exited $?" >&2
        for f in scaling.csv speedup.png report.md; do
            cp "$work/$strategy/$f" "$out/$strategy-$f" || true
        done
    done
    ls -l "$out"
    ;;
*)
    echo "usage: bash benchmarks/device_scaling.sh prepare|run" >&2
    exit 2
    ;;
esac
