"""What an optional compiled kernel would take off a tick, measured rather than estimated.

Issue 17 allows a compiled kernel only as an optional extra, and only if the figures show it
pays for its install weight. These are the figures: bench/compiled_reference.c (the
controller's evaluate_flat on its usual path and the allocator's exact x = P w, transcribed
operation for operation) is built with this machine's C compiler, checked bit for bit against
the Python it transcribes on every state, and timed beside it, warm and right after a sleep.
In the timed pair the service's own glue stays Python (GeometricController on its flat tuples,
ControlStep.allocate, ExactAllocation): only the two kernels change, as they would in the extra.

Nothing here runs in flight. It builds on Linux only (a plain `-shared` link). Where there is
no compiler or no Python headers, or the C no longer matches the Python, the rows say so.
"""

from __future__ import annotations

import importlib.util
import os
import shlex
import struct
import subprocess
import sys
import sysconfig
import tempfile

from bench.timing import summary_us, time_after_sleep, time_calls

SOURCE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "compiled_reference.c")
# -ffp-contract=off: no fused multiply-add, which Python's float arithmetic never does, so the
# same operations in the same order give the same bits.
CFLAGS = ("-O2", "-ffp-contract=off", "-fPIC", "-shared")


class Unavailable(Exception):
    """The compiled reference cannot be built or does not apply here (the message says why)."""


def build(directory: str):
    """Compile SOURCE into `directory` and import it; raises Unavailable with the reason."""
    if not sys.platform.startswith("linux"):
        raise Unavailable(f"built on Linux only (this is {sys.platform})")
    cc = shlex.split(sysconfig.get_config_var("CC") or "cc")
    paths = sysconfig.get_paths()
    includes = dict.fromkeys((paths["include"], paths["platinclude"]))  # the same directory on most builds
    if not os.path.exists(os.path.join(paths["include"], "Python.h")):
        raise Unavailable(f"no Python headers ({paths['include']}/Python.h)")
    target = os.path.join(directory, "compiled_reference" + sysconfig.get_config_var("EXT_SUFFIX"))
    cmd = [*cc, *CFLAGS, *(f"-I{d}" for d in includes), SOURCE, "-o", target]
    try:
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired) as e:
        raise Unavailable(f"no C compiler ({cc[0]}: {e})") from None
    if done.returncode != 0:
        lines = done.stderr.strip().splitlines()
        said = next((ln for ln in lines if "error" in ln), lines[-1] if lines else f"exit {done.returncode}")
        raise Unavailable(f"{cc[0]} failed: {said.strip()}")
    spec = importlib.util.spec_from_file_location("compiled_reference", target)
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)  # the library stays mapped after its file is deleted
    except ImportError as e:
        raise Unavailable(f"the built module does not load: {e}") from None
    return module


def configure(module, controller, allocator) -> None:
    """Give the module the controller's and allocator's constants; Unavailable off its path."""
    c = controller
    if not (c._Jdiag and c._Kdiag and c._Kd_is_diag and c._g_is_vertical):
        raise Unavailable("the reference covers diagonal J, Kp1 and Kd with gravity along z only")
    if allocator._exact_fn is None:
        raise Unavailable("the allocator has no exact path (rank < 6)")
    try:
        module.setup((float(c.mass), float(c._kp2), *c._Hd, *c._Jd, *c._Kd_diag, float(c._g[2]), float(c._half_trK)),
                     allocator._P.tolist(), [int(i) for i in allocator._act], allocator._lo.tolist(), allocator._hi.tolist(),
                     int(allocator.n_rotors))  # fmt: skip
    except (TypeError, ValueError) as e:  # e.g. more rotors than the C holds
        raise Unavailable(f"the reference does not take this airframe: {e}") from None


def bits(value) -> bytes | None:
    """The IEEE bits of every float in a nested tuple/list (None stays None): unlike ==, this
    tells 0.0 from -0.0."""
    if value is None:
        return None
    flat: list = []
    stack = [value]
    while stack:
        v = stack.pop()
        if isinstance(v, (tuple, list)):
            stack.extend(reversed(v))
        else:
            flat.append(float(v))
    return struct.pack(f"<{len(flat)}d", *flat)


def check_identical(module, controller, allocator, flat) -> int:
    """Both kernels on every (x, r): the same floats, bit for bit. Returns how many allocations
    were exact (inside the box); raises AssertionError at the first state that differs."""
    exact = 0
    for k, (x, r, *_) in enumerate(flat):
        ours, theirs = controller.evaluate_flat(x, r), module.evaluate_flat(x, r)
        if bits(ours) != bits(theirs):
            raise AssertionError(f"state {k}: controller {ours} != compiled {theirs}")
        a, b = allocator._exact_fn(*ours[0]), module.exact(*ours[0])
        if bits(a) != bits(b):
            raise AssertionError(f"state {k}: allocation {a} != compiled {b}")
        exact += a is not None
    return exact


def rows(python_pair, service, flat, reps: int, n_sleep: int, period: float = 0.004) -> dict:
    """`controller+allocation_compiled` (warm) and `..._after_sleep`, each beside the Python pair
    `python_pair(x, r, R)` timed in the same run. `service` is a spare OffboardService of the same
    deployment: its allocator's exact function is swapped for the compiled one."""
    names = ("controller+allocation_compiled", "controller+allocation_compiled_after_sleep")
    ctrl, step = service.controller, service.step

    def not_measured(why: str) -> dict:
        return {n: {"median": None, "p99": None, "unit": "us", "baseline_median": None, "note": f"not measured: {why}"} for n in names}

    if not flat:
        return not_measured("no states to compare on")
    with tempfile.TemporaryDirectory(prefix="hexa-compiled-") as tmp:
        try:
            module = build(tmp)
            configure(module, ctrl, step.allocator)
        except Unavailable as e:
            return not_measured(str(e))
    try:
        exact = check_identical(module, ctrl, step.allocator, flat)
    except AssertionError as e:  # the Python changed: the reference times something else now
        return not_measured(f"the compiled reference no longer matches the Python ({e}); update {os.path.basename(SOURCE)}")
    step.allocator._exact_fn = module.exact  # only this spare service: the glue stays Python

    def compiled_pair(x, r, R):
        return step.allocate(x, module.evaluate_flat(x, r)[0])

    if any(bits(compiled_pair(*c).thrust_list) != bits(python_pair(*c).thrust_list) for c in flat):
        return not_measured("the compiled pair's thrusts differ from the Python pair's")
    warm = time_calls(compiled_pair, flat, repeats=reps)
    base = time_calls(python_pair, flat, repeats=reps)
    py_slept, c_slept = time_after_sleep([python_pair, compiled_pair], flat, n_sleep, period)
    said = f"bench/compiled_reference.c ({' '.join(CFLAGS)}), bit-identical to the Python on {len(flat)} states ({exact} exact)"
    return {
        names[0]: {**summary_us(warm, base),
                   "note": f"what an optional compiled kernel would take: evaluate_flat + exact allocation in C, the glue in Python; {said}; baseline the Python pair"},
        names[1]: {**summary_us(c_slept, py_slept),
                   "note": f"the same, each call right after a {period * 1e3:g} ms sleep ({n_sleep} each, alternating); baseline the Python pair after the same sleeps"},
    }  # fmt: skip
