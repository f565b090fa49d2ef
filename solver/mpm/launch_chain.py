"""Programmatic dependent launch for the captured substep graphs (CUDA, sm_90 and later).

In a CUDA graph a kernel starts only after the kernel before it has completed. Between the two,
the next grid is launched and its blocks are dispatched while the multiprocessors sit idle. That
happens five times a substep and 2,000 times a frame, and ncu shows every substep kernel's SMs
idle for about 30 % of its elapsed cycles (bench/GPU_NOTES.md). A programmatic edge (Hopper)
lets the downstream kernel's blocks be dispatched as soon as every block of the upstream kernel
has started. Each block then waits in `chain_wait()` (PTX griddepcontrol.wait: the upstream
grids have completed and their writes are visible) before its first memory access, so the
launch and dispatch overlap the upstream kernel's tail.

Safety rests on one rule: `link_kernel_chain` makes an edge programmatic only where both ends are
kernel nodes of kernels named in the caller's set, and every kernel in that set calls
`chain_wait()` as its first statement. Every other edge keeps its full dependency: memsets,
copies, Warp's own kernels, and edges into any node that is not a kernel.

`chain_wait()` also issues griddepcontrol.launch_dependents, so a kernel lets its own
dependents launch as soon as all of its blocks run. Without the programmatic edge the two
instructions do nothing, and on the CPU, or on a CUDA target older than sm_90, they are not
compiled in. `chain_compiled` reports which was compiled, so that no graph gets programmatic
edges into kernels that would not wait.
"""

from __future__ import annotations

import ctypes
import re

import warp as wp

wp.set_module_options({"enable_backward": False})

_CHAIN_WAIT = """
#if defined(__CUDA_ARCH__) && (__CUDA_ARCH__ >= 900)
    asm volatile("griddepcontrol.launch_dependents;" ::: "memory");
    asm volatile("griddepcontrol.wait;" ::: "memory");
#endif
"""

_CHAIN_COMPILED = """
#if defined(__CUDA_ARCH__) && (__CUDA_ARCH__ >= 900)
    return 1;
#else
    return 0;
#endif
"""


@wp.func_native(_CHAIN_WAIT)
def chain_wait():
    """Let this kernel's dependents launch; wait for the grids this one depends on (see the
    module doc). Must come before the kernel's first memory access."""
    ...


@wp.func_native(_CHAIN_COMPILED)
def _chain_compiled() -> int:
    ...


@wp.kernel
def _probe_chain(out: wp.array(dtype=int)):
    out[0] = _chain_compiled()


_compiled_on = {}  # device alias -> the probe's answer (one launch and read a device, not a solver)


def chain_compiled(device) -> bool:
    """True when kernels compiled for `device` contain chain_wait's instructions (CUDA, target
    sm_90 or later). Warp compiles every module for a device with the same target, so this
    module's probe speaks for the solver's kernels."""
    dev = wp.get_device(device)
    if not dev.is_cuda:
        return False
    if dev.alias not in _compiled_on:
        out = wp.zeros(1, dtype=int, device=dev)
        wp.launch(_probe_chain, dim=1, inputs=[out], device=dev)
        _compiled_on[dev.alias] = bool(out.numpy()[0])
    return _compiled_on[dev.alias]


# --------------------------------------------------------------------------- CUDA driver calls

_NODE_TYPE_KERNEL = 0  # CU_GRAPH_NODE_TYPE_KERNEL
_PORT_PROGRAMMATIC = 1  # CU_GRAPH_KERNEL_NODE_PORT_PROGRAMMATIC
_DEPENDENCY_PROGRAMMATIC = 1  # CU_GRAPH_DEPENDENCY_TYPE_PROGRAMMATIC


class _EdgeData(ctypes.Structure):  # CUgraphEdgeData (CUDA 12.3)
    _fields_ = [("from_port", ctypes.c_ubyte), ("to_port", ctypes.c_ubyte), ("type", ctypes.c_ubyte),
                ("reserved", ctypes.c_ubyte * 5)]


_driver_api = None


def _driver():
    """The driver entry points used here (CUDA 12.3+), or None where they are missing."""
    global _driver_api
    if _driver_api is None:
        vp, st = ctypes.c_void_p, ctypes.c_size_t
        signatures = {
            "cuGraphNodeGetType": [vp, ctypes.POINTER(ctypes.c_int)],
            "cuGraphKernelNodeGetParams_v2": [vp, vp],
            "cuFuncGetName": [ctypes.POINTER(ctypes.c_char_p), vp],
            "cuKernelGetName": [ctypes.POINTER(ctypes.c_char_p), vp],
            "cuGraphGetEdges_v2": [vp, vp, vp, vp, ctypes.POINTER(st)],
            "cuGraphRemoveDependencies_v2": [vp, vp, vp, vp, st],
            "cuGraphAddDependencies_v2": [vp, vp, vp, vp, st],
        }
        api = {}
        try:
            lib = ctypes.CDLL("libcuda.so.1")
            for name, args in signatures.items():
                f = getattr(lib, name)
                f.argtypes, f.restype = args, ctypes.c_int
                api[name] = f
        except (OSError, AttributeError):
            api = {}
        _driver_api = api
    return _driver_api or None


def _check(result: int, what: str):
    if result != 0:
        raise RuntimeError(f"launch_chain: {what} failed (CUresult {result})")


def _kernel_name(api, node) -> str | None:
    kind = ctypes.c_int()
    _check(api["cuGraphNodeGetType"](node, ctypes.byref(kind)), "cuGraphNodeGetType")
    if kind.value != _NODE_TYPE_KERNEL:
        return None
    # CUDA_KERNEL_NODE_PARAMS_v2: the CUfunction at slot 0, the CUkernel at slot 7 (a launch
    # through the library API sets that one instead)
    params = (ctypes.c_void_p * 16)()
    _check(api["cuGraphKernelNodeGetParams_v2"](node, ctypes.cast(params, ctypes.c_void_p)), "cuGraphKernelNodeGetParams")
    name = ctypes.c_char_p()
    if params[0]:
        _check(api["cuFuncGetName"](ctypes.byref(name), params[0]), "cuFuncGetName")
    elif params[7]:
        _check(api["cuKernelGetName"](ctypes.byref(name), params[7]), "cuKernelGetName")
    return name.value.decode() if name.value else None


def _ptr(array) -> ctypes.c_void_p:
    return ctypes.cast(array, ctypes.c_void_p)


def _warp_key(symbol: str) -> str | None:
    """The Warp kernel key of a compiled forward symbol ("p2g_particles_7f7f9cac_cuda_kernel_forward")."""
    m = re.fullmatch(r"(.+)_[0-9a-f]+_cuda_kernel_forward", symbol)
    return m.group(1) if m else None


def link_kernel_chain(graph: wp.Graph, chained_keys) -> int:
    """Make every kernel-to-kernel edge of a captured, not yet instantiated graph programmatic
    where both kernels are in `chained_keys` (Warp kernel keys of kernels that call chain_wait()
    first). Returns the number of edges changed: 0 where the driver lacks the calls."""
    api = _driver()
    if api is None or not getattr(graph, "graph", None) or getattr(graph, "graph_exec", None) is not None:
        return 0
    g = graph.graph
    edges = _graph_edges(api, g)
    keys = set(chained_keys)
    chained = {}

    def is_chained(node) -> bool:
        if node not in chained:
            symbol = _kernel_name(api, node)
            chained[node] = symbol is not None and _warp_key(symbol) in keys
        return chained[node]

    try:
        picked = [(x, y) for x, y, d in edges
                  if d.type == 0 and d.from_port == 0 and is_chained(x) and is_chained(y)]
    except RuntimeError:  # a node the driver would not describe: leave the graph as captured
        return 0
    if not picked:
        return 0
    if _relink(api, g, [x for x, _ in picked], [y for _, y in picked]):
        return len(picked)
    # The driver refused the batch (an H100 with CUDA 13 answered CUDA_ERROR_NOT_SUPPORTED for
    # the graphs that prepare the collider samples in line): edge by edge, each refused one kept
    # as captured, a full dependency.
    return sum(_relink(api, g, [x], [y]) for x, y in picked)


def _graph_edges(api, g) -> list:
    """(source, target, edge data) of every edge of graph g, the nodes as driver handles."""
    count = ctypes.c_size_t(0)
    _check(api["cuGraphGetEdges_v2"](g, None, None, None, ctypes.byref(count)), "cuGraphGetEdges")
    n = count.value
    if n == 0:
        return []
    src, dst, data = (ctypes.c_void_p * n)(), (ctypes.c_void_p * n)(), (_EdgeData * n)()
    _check(api["cuGraphGetEdges_v2"](g, _ptr(src), _ptr(dst), _ptr(data), ctypes.byref(count)), "cuGraphGetEdges")
    return [(src[i], dst[i], data[i]) for i in range(count.value)]


def _relink(api, g, sources, targets) -> bool:
    """Replace the full edges sources[k] -> targets[k] with programmatic ones; on a refusal leave
    (or put back) the full edges, as a graph missing one would race."""
    m = len(sources)
    a, b = (ctypes.c_void_p * m)(*sources), (ctypes.c_void_p * m)(*targets)
    old = (_EdgeData * m)()
    new = (_EdgeData * m)(*(_EdgeData(_PORT_PROGRAMMATIC, 0, _DEPENDENCY_PROGRAMMATIC) for _ in range(m)))
    if api["cuGraphRemoveDependencies_v2"](g, _ptr(a), _ptr(b), _ptr(old), m) != 0:
        # should the refusal have come after some removals, put back what is missing
        present = {(x, y) for x, y, _ in _graph_edges(api, g)}
        lost = [(x, y) for x, y in zip(sources, targets) if (x, y) not in present]
        if lost:
            k = len(lost)
            la, lb = (ctypes.c_void_p * k)(*(x for x, _ in lost)), (ctypes.c_void_p * k)(*(y for _, y in lost))
            _check(api["cuGraphAddDependencies_v2"](g, _ptr(la), _ptr(lb), _ptr((_EdgeData * k)()), k),
                   "cuGraphAddDependencies (restoring)")
        return False
    if api["cuGraphAddDependencies_v2"](g, _ptr(a), _ptr(b), _ptr(new), m) != 0:
        _check(api["cuGraphAddDependencies_v2"](g, _ptr(a), _ptr(b), _ptr(old), m), "cuGraphAddDependencies (restoring)")
        return False
    return True
