"""Eight-lane float64 vectors for numba kernels (private; used by :func:`_kernels.run_multi`).

numba vectorises only innermost loops and keeps no array element in a register across a loop
(it cannot prove the arrays do not alias), so a loop that accumulates over the band's diagonals
for eight series at once would load and store its accumulators every diagonal.  These
intrinsics expose LLVM's ``<8 x double>`` as a numba value type, :data:`f64x8`, so that such
accumulators are SSA values (registers) across the loop.  One vector is one AVX-512 register
(two AVX2 registers: LLVM splits it).

Arithmetic is plain IEEE ``fadd``/``fsub``/``fmul`` on every lane, with no fast-math flags: no
reassociation, no contraction into FMA, so a lane gives the same bits as the scalar code that
does the same operations in the same order.  Loads and stores take a C-contiguous array and a
flat element offset (``a.data + i``); they are not bounds-checked and need no alignment.

numba's on-disk cache of a kernel is keyed on the kernel's own source file: after editing this
module, touch ``_kernels.py`` (or clear its ``__pycache__``) so that the kernels recompile.
"""

from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.extending import intrinsic, models, register_model

__all__ = ["VLANES", "address", "f64x8", "prefetchw", "vadd", "vbcast", "vget", "vload", "vmul",
           "vsplat", "vstore", "vsub", "vtstore", "vzero"]

VLANES = 8
_VTY = ir.VectorType(ir.DoubleType(), VLANES)
_I32 = ir.IntType(32)


class F64x8(types.Type):
    """numba type of an ``<8 x double>`` value."""

    def __init__(self):
        super().__init__(name="f64x8")


f64x8 = F64x8()


@register_model(F64x8)
class _F64x8Model(models.PrimitiveModel):
    def __init__(self, dmm, fe_type):
        super().__init__(dmm, fe_type, _VTY)


def _elem_ptr(context, builder, aty, ary, idx):
    a = context.make_array(aty)(context, builder, ary)
    return builder.gep(a.data, [idx])


def _check_array(arr):
    if not (isinstance(arr, types.Array) and arr.dtype == types.float64 and arr.layout == "C"):
        raise TypeError(f"expected a C-contiguous float64 array, got {arr}")


def _splat(builder, x):
    v = builder.insert_element(ir.Constant(_VTY, ir.Undefined), x, ir.Constant(_I32, 0))
    mask = ir.Constant(ir.VectorType(_I32, VLANES), [0] * VLANES)
    return builder.shuffle_vector(v, ir.Constant(_VTY, ir.Undefined), mask)


@intrinsic
def vload(typingctx, arr, idx):
    """``a.flat[idx:idx + 8]`` as a vector."""
    _check_array(arr)

    def codegen(context, builder, sig, args):
        p = _elem_ptr(context, builder, sig.args[0], args[0], args[1])
        return builder.load(builder.bitcast(p, _VTY.as_pointer()), align=8)

    return f64x8(arr, types.intp), codegen


@intrinsic
def vstore(typingctx, arr, idx, v):
    """``a.flat[idx:idx + 8] = v``."""
    _check_array(arr)

    def codegen(context, builder, sig, args):
        p = _elem_ptr(context, builder, sig.args[0], args[0], args[1])
        builder.store(args[2], builder.bitcast(p, _VTY.as_pointer()), align=8)
        return context.get_dummy_value()

    return types.none(arr, types.intp, f64x8), codegen


@intrinsic
def vbcast(typingctx, arr, idx):
    """``a.flat[idx]`` in every lane (one scalar load, no index fix-up)."""
    _check_array(arr)

    def codegen(context, builder, sig, args):
        return _splat(builder, builder.load(
            _elem_ptr(context, builder, sig.args[0], args[0], args[1])))

    return f64x8(arr, types.intp), codegen


@intrinsic
def vsplat(typingctx, x):
    """The scalar ``x`` in every lane."""
    def codegen(context, builder, sig, args):
        return _splat(builder, args[0])

    return f64x8(types.float64), codegen


@intrinsic
def vzero(typingctx):
    """+0.0 in every lane."""
    def codegen(context, builder, sig, args):
        return ir.Constant(_VTY, [0.0] * VLANES)

    return f64x8(), codegen


def _binary(op):
    def typer(typingctx, a, b):
        def codegen(context, builder, sig, args):
            return getattr(builder, op)(args[0], args[1])

        return f64x8(f64x8, f64x8), codegen

    typer.__name__ = f"v{op[1:]}"
    typer.__doc__ = f"Lane-wise IEEE ``{op}`` (no fast-math flags)."
    return intrinsic(typer)


vadd = _binary("fadd")
vsub = _binary("fsub")
vmul = _binary("fmul")


@intrinsic
def vget(typingctx, v, lane):
    """Lane ``lane`` of ``v`` (0 <= lane < 8)."""
    def codegen(context, builder, sig, args):
        return builder.extract_element(args[0], args[1])

    return types.float64(f64x8, types.intp), codegen


@intrinsic
def prefetchw(typingctx, arr, idx):
    """Hint: fetch the cache line of ``a.flat[idx]`` for writing (no fault on any address)."""
    _check_array(arr)

    def codegen(context, builder, sig, args):
        p = _elem_ptr(context, builder, sig.args[0], args[0], args[1])
        i8p = builder.bitcast(p, ir.IntType(8).as_pointer())
        fnty = ir.FunctionType(ir.VoidType(), [i8p.type, _I32, _I32, _I32])
        name = "llvm.prefetch.p0"
        fn = builder.module.globals.get(name)
        if fn is None:
            fn = ir.Function(builder.module, fnty, name)
        builder.call(fn, [i8p, ir.Constant(_I32, 1), ir.Constant(_I32, 3), ir.Constant(_I32, 1)])
        return context.get_dummy_value()

    return types.none(arr, types.intp), codegen


@intrinsic
def address(typingctx, arr):
    """Address of ``arr``'s first element (to align work buffers)."""
    _check_array(arr)

    def codegen(context, builder, sig, args):
        a = context.make_array(sig.args[0])(context, builder, args[0])
        return builder.ptrtoint(a.data, ir.IntType(64))

    return types.intp(arr), codegen


def _transpose_masks():
    """Shuffle masks of the 3-stage 8 x 8 transpose (swap the off-diagonal h x h blocks)."""
    stages = []
    for h in (1, 2, 4):
        lo = [c if c & h == 0 else VLANES + c - h for c in range(VLANES)]
        hi = [c + h if c & h == 0 else VLANES + c for c in range(VLANES)]
        stages.append((h, lo, hi))
    return stages


@intrinsic
def vtstore(typingctx, dst, idx, stride, src, sidx, sstride, nl):
    """Transposed store of an 8 x 8 block: for lanes l < nl,
    ``dst.flat[idx + l * stride + r] = src.flat[sidx + r * sstride + l]``, r = 0..7.

    Scatters eight lane-major vectors (one per output column) to eight series' rows with
    unit-stride stores (24 shuffles, no gathers or scalar extracts).
    """
    _check_array(dst)
    _check_array(src)

    def codegen(context, builder, sig, args):
        dst_a, idx_, stride_, src_a, sidx_, sstride_, nl_ = args
        d = context.make_array(sig.args[0])(context, builder, dst_a)
        s = context.make_array(sig.args[3])(context, builder, src_a)
        vecs = []
        for r in range(VLANES):
            off = builder.add(sidx_, builder.mul(sstride_, ir.Constant(sstride_.type, r)))
            p = builder.bitcast(builder.gep(s.data, [off]), _VTY.as_pointer())
            vecs.append(builder.load(p, align=8))
        for h, lo, hi in _transpose_masks():
            mlo = ir.Constant(ir.VectorType(_I32, VLANES), lo)
            mhi = ir.Constant(ir.VectorType(_I32, VLANES), hi)
            new = list(vecs)
            for r in range(VLANES):
                if r & h == 0:
                    a, b = vecs[r], vecs[r + h]
                    new[r] = builder.shuffle_vector(a, b, mlo)
                    new[r + h] = builder.shuffle_vector(a, b, mhi)
            vecs = new
        for lane in range(VLANES):
            ok = builder.icmp_signed("<", ir.Constant(nl_.type, lane), nl_)
            with builder.if_then(ok, likely=True):
                off = builder.add(idx_, builder.mul(stride_, ir.Constant(stride_.type, lane)))
                p = builder.bitcast(builder.gep(d.data, [off]), _VTY.as_pointer())
                builder.store(vecs[lane], p, align=8)
        return context.get_dummy_value()

    return types.none(dst, types.intp, types.intp, src, types.intp, types.intp, types.intp), codegen
