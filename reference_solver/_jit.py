"""Common numba options for every kernel of the reference solver.

Floating-point flags are chosen knowingly:

* no ``nnan`` / ``ninf``: they let LLVM delete ``x != x`` and ``isfinite``
  tests, and NaN detection is a required feature (``SimulationError``);
* no ``contract`` (FMA) and no ``reassoc`` / ``arcp``: LIGGGHTS-PUBLIC as
  packaged is compiled for baseline x86-64 without FMA contraction, so strict
  IEEE evaluation in the same operation order lets two-body trajectories agree
  with the real engine to the last bit; allowing FMA made the vectorised
  contact law only ~6 % faster (17.5 vs 18.5 ns per contact), a few percent of
  a step, so we keep the exact agreement;
* ``nsz`` (ignore the sign of zero) is harmless for this physics and kept.

``error_model='numpy'`` makes a division by zero give inf/NaN (caught by our
checks) instead of a Python exception branch in every division.
``cache=True`` stores compiled machine code next to the sources so that only
the first process pays the compile time.

One compile a signature.  numba compiles a called kernel once for every
distinct tuple of argument *types*, and two rules made it compile most of the
code two to six times over, for nothing:

* a ``prange`` index is ``int64`` while the caller is typed and ``uint64`` in
  the parallel loop's body, so a function called with it was compiled for
  both (only the second ever ran);
* a constant argument is a type of its own (``Literal[int](64)``, the full
  batch), and a counter started as ``nb = 0`` is typed ``Literal[int](0)`` for
  a while during type inference: a call taking either was compiled for that
  literal too.  The full batch ran no faster for its constant length (A/B in
  one process, pair strategy, hopper bed: pair phase 414.2 against 414.4 us).

So the parallel loops pass ``np.uint64(c)`` (the body's own type: with a
signed index the 1-thread pair phase ran 5-10 % slower in two A/B sittings,
with the unsigned one as fast as before), counters start at ``np.int64(0)``
and the full batch passes ``np.int64(BATCH)``.  Of the 241 kernel compiles of
the test suite 123 were such twins; the hopper scene's cold warm-up made 63
compiles in 121.2 s with them, 42 in 86.4 s without (compiled side by side).
``tests/test_reference_core.py`` checks that none come back.
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numba
from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic

# Threading layer: numba prefers TBB when it is installed, but TBB's per-call
# arena set-up made a 2-thread prange launch cost 0.4-0.8 ms here against a few
# microseconds with OpenMP, which dominates a DEM step of a small scene.  We
# ask for OpenMP unless the user chose a layer (NUMBA_THREADING_LAYER); numba
# falls back by itself if OpenMP is unavailable.  This is process-wide and is
# only applied before numba has started its thread pool.
#
# OpenMP wait policy.  libgomp's default (spin a while at a barrier, then
# sleep) scaled a DEM step to 1.96x on 2 idle cores here.  But on a machine
# whose cores are already busy (2 cores, a LIGGGHTS run beside us) a
# preempted spinning worker stalls every parallel region: the same 2-thread
# run fell to 1/15 of the 1-thread speed, while OMP_WAIT_POLICY=PASSIVE
# (workers sleep at once) kept it level with 1 thread.  PASSIVE costs dearly
# on free cores, though: a parallel region took 35-50 us instead of 1.4 us,
# and the hopper_small bed on 2 threads ran at 4.7-5.0 instead of 11.5 M
# particle-steps/s.  So PASSIVE is chosen only when the cores are busy *now*:
# the 1-minute load average alone is not enough, since it still counts jobs
# that have just finished (a benchmark's previous point: after a 2-rank
# LIGGGHTS run it reads ~1.6-2 for a minute on idle cores).  When the load
# average says busy, two reads of /proc/stat 0.2 s apart say how many cores
# are busy at this moment, and decide.  libgomp reads the variable when numba
# loads it, i.e. at the first parallel kernel call, after this import.  The
# choice and its reason are in OMP_WAIT_POLICY_CHOICE (run.json records it).


def busy_cores_now(interval: float = 0.2):
    """Cores busy right now (from two reads of /proc/stat), or None where unavailable."""
    import time

    def read():
        with open("/proc/stat") as fh:
            ticks = [int(v) for v in fh.readline().split()[1:9]]
        return sum(ticks), ticks[3] + ticks[4]  # all, idle + iowait
    try:
        total0, idle0 = read()
        time.sleep(interval)
        total1, idle1 = read()
    except (OSError, ValueError, IndexError):
        return None
    if total1 <= total0:
        return None
    return (os.cpu_count() or 1) * (1.0 - (idle1 - idle0) / (total1 - total0))


def choose_wait_policy(load1, ncpu, busy_now=busy_cores_now):
    """``(policy, reason)``: "PASSIVE" when the cores are busy, else None (libgomp's default).

    ``load1`` the 1-minute load average (None if unknown), ``ncpu`` the core count,
    ``busy_now`` a callable giving the cores busy at this moment (None if unknown);
    it is only called when the load average says busy."""
    limit = ncpu - 0.5
    if load1 is None or load1 <= limit:
        return None, "libgomp default"
    now = busy_now()
    if now is None:
        return "PASSIVE", f"PASSIVE (1-minute load {load1:.1f} on {ncpu} cores at import)"
    if now > limit:
        return "PASSIVE", (f"PASSIVE (cores busy at import: 1-minute load {load1:.1f}, "
                           f"{now:.1f} of {ncpu} cores busy)")
    return None, (f"libgomp default (1-minute load {load1:.1f} from finished jobs, "
                  f"{now:.1f} of {ncpu} cores busy at import)")


def wait_policy(environ=os.environ) -> str:
    """``OMP_WAIT_POLICY`` as libgomp reads it (case and surrounding blanks ignored):
    ``"ACTIVE"``, ``"PASSIVE"``, another value, or ``""`` where it is not set."""
    return environ.get("OMP_WAIT_POLICY", "").strip().upper()


def workers_sleep(environ=os.environ) -> bool:
    """Whether OpenMP's workers sleep at every barrier (``OMP_WAIT_POLICY=PASSIVE``, as
    chosen at import on busy cores or set by the user, in any case): the compiled steps
    then run two regions a step (``Simulation._choose_regions``), and a run on more than
    one thread says so in its warnings (``runner.run_reference``)."""
    return wait_policy(environ) == "PASSIVE"


def idle_workers_spin(environ=os.environ) -> bool:
    """Whether libgomp's idle workers go on spinning after a parallel region ends.

    With ``OMP_WAIT_POLICY=ACTIVE`` libgomp spins for minutes before it sleeps, so
    once a run has started numba's thread pool, one core per idle worker stays busy
    for the rest of the process.  A process that goes on to time other runs (``lgh
    scaling``: the next points, LIGGGHTS' ranks, the machine check) times them
    beside that spinning: on this
    project's 2-vCPU VM (session 23) LIGGGHTS on 2 ranks then read 31 % efficient
    instead of 95 %, and the machine check after the runs 50 % instead of 98 %.
    libgomp's default spins for a moment, then sleeps (tests/test_scaling.py
    measures both)."""
    return wait_policy(environ) == "ACTIVE"


OMP_WAIT_POLICY_CHOICE = os.environ.get("OMP_WAIT_POLICY", "")
if "OMP_WAIT_POLICY" not in os.environ:
    try:
        _load1 = os.getloadavg()[0]
    except OSError:  # pragma: no cover - no load average on this platform
        _load1 = None
    _policy, OMP_WAIT_POLICY_CHOICE = choose_wait_policy(_load1, os.cpu_count() or 1)
    if _policy is not None:
        os.environ["OMP_WAIT_POLICY"] = _policy
else:
    OMP_WAIT_POLICY_CHOICE = f"{OMP_WAIT_POLICY_CHOICE} (set by the user)"
if "NUMBA_THREADING_LAYER" not in os.environ:
    try:
        from numba.np.ufunc import parallel as _parallel
        if not getattr(_parallel, "_is_initialized", False):
            numba.config.THREADING_LAYER = "omp"
    except Exception:  # pragma: no cover - numba internals moved
        pass



def drop_stale_cache(package: Path) -> bool:
    """Delete numba's cached kernels of ``package`` when any of its sources changed.

    numba keys a cached kernel by the stamp of its *own* source file only, and
    links the functions it calls from other modules into it: after a change to
    walls.py alone (a ``git pull``, an edit), ``finish.finish_forces`` would go on
    running the old wall law from the cache, silently.  So the package's cache
    (``__pycache__/*.nbi``/``*.nbc``, numba's default place) is dropped whenever
    the hash of all its sources differs from the one recorded with it; the next
    run compiles anew (about a minute).  True if the cache was dropped."""
    digest = hashlib.sha256()
    for src in sorted(package.glob("*.py")):
        digest.update(src.name.encode() + b"\0" + src.read_bytes())
    cache = package / "__pycache__"
    stamp = cache / "kernel-sources.sha256"
    try:
        if stamp.read_text() == digest.hexdigest():
            return False
    except OSError:
        pass
    try:
        for entry in list(cache.glob("*.nbi")) + list(cache.glob("*.nbc")):
            entry.unlink(missing_ok=True)
        cache.mkdir(exist_ok=True)
        tmp = cache / f"kernel-sources.sha256.{os.getpid()}"
        tmp.write_text(digest.hexdigest())
        tmp.replace(stamp)
    except OSError:  # a read-only install: numba then caches elsewhere (or not at all)
        pass
    return True


drop_stale_cache(Path(__file__).resolve().parent)


def lock_cache_writes() -> bool:
    """Make numba's cache writes one process at a time (an ``flock`` on a file in the
    cache folder), so that processes compiling at once cannot mix their entries.

    numba saves a compiled kernel by reading the kernel's index, taking the first free
    data-file number, writing the index and then the data file, with no lock: two
    processes saving two signatures of one kernel at the same moment (a sweep's points
    or a batch array started together, ``tests/warm_kernels.py``'s workers) can both
    take number n, and the index of one then names the other's machine code, which the
    next run loads for the wrong argument types.  Each write itself is atomic (a
    temporary file renamed), so reads need no lock.  False where numba's cache
    internals are not as expected (the writes then stay as numba does them)."""
    import fcntl

    from numba.core import caching

    cls = getattr(caching, "IndexDataCacheFile", None)
    save = getattr(cls, "save", None)
    if save is None or not hasattr(cls, "_load_index"):
        return False
    if hasattr(save, "numba_save"):  # installed already
        return True

    def locked_save(self, key, data):
        try:
            fh = open(os.path.join(self._cache_path, "reference-solver-save.lock"), "a")
        except OSError:  # a read-only folder: numba cannot save there either
            return save(self, key, data)
        with fh:
            fcntl.flock(fh, fcntl.LOCK_EX)  # released when fh closes
            return save(self, key, data)

    locked_save.numba_save = save
    cls.save = locked_save
    return True


lock_cache_writes()

FASTMATH = {"nsz"}

JIT = dict(cache=True, nogil=True, fastmath=FASTMATH, error_model="numpy")

#: serial kernel
njit = numba.njit(**JIT)
#: helper function compiled on its own and called.  LLVM may inline it, but need not:
#: the wall-geometry helpers stayed calls (mesh kernel 58.5 against 48.7 us inlined),
#: so a helper inside a per-candidate or per-contact loop uses njit_always_inline
njit_inline = numba.njit(inline="never", **JIT)
#: helper inlined into its caller at numba IR level (needed for SIMD loops)
njit_always_inline = numba.njit(inline="always", **JIT)
#: serial helper of the step loop, compiled without reference counting.  numba keeps a
#: count of references on every array's memory block, and a compiled function that
#: receives arrays adds one to the count of each at its start and takes it off at its end:
#: an atomic read-modify-write of the array's memory block, shared by every thread.
#: pair._flush_slots did so for 14 arrays at each batch of 64 contacts, the chunk and
#: wall functions for dozens at every step.  Functions made with this decorator borrow
#: their arguments instead (they are only ever called with arrays their caller keeps
#: alive), so they must not create, return or keep an array: numba refuses to compile
#: one that allocates (``a.max()`` needs it, hence ``stepper._largest``).  What they call
#: is compiled the same way.  Measured (session 17, hopper_small, owner, in-process,
#: paired 100-step calls, the same bits): the pair phase 3 % and the step 2 % shorter,
#: on 1 thread as on 2.  ``_nrt`` is numba's own (underscored) option: a numba without it
#: gets plain :data:`njit` here, the same results ~2 % slower, instead of a failed compile.
try:
    from numba.core.cpu import CPUTargetOptions as _Options
    HAS_BORROW = hasattr(_Options, "_nrt")
except ImportError:  # pragma: no cover - numba internals moved
    HAS_BORROW = False
njit_borrow = numba.njit(_nrt=False, **JIT) if HAS_BORROW else njit
#: kernel parallelised with prange
njit_parallel = numba.njit(parallel=True, **JIT)

prange = numba.prange


@intrinsic
def cycles(typingctx):
    """The CPU's cycle counter (``llvm.readcyclecounter``: the TSC on x86-64, a
    constant rate), for the phase timers of compiled code (numba has no clock)."""
    def codegen(context, builder, signature, args):
        fnty = ir.FunctionType(ir.IntType(64), [])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.readcyclecounter")
        return builder.call(fn, [])
    return types.int64(), codegen
