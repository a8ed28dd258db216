"""Compiled single-core inference (numba): the arithmetic of :mod:`fast_rollout` in one call.

The numpy kernel (``fast_rollout.InferenceKernel``, the reference) spends most of a 16-step
rollout on per-operation overhead (~60 numpy calls per imagined step, each ~1-2 us at these sizes)
and on streaming ~3.2 MB of float32 weights per imagined step through a 2 MB L2 cache. This module
runs the same computation (same layer folding, same step order) as one numba-compiled function per
call, with every weight packed into one contiguous buffer:

* ``fp32``: float32 weights; the same numbers as the reference up to float32 rounding (the sums
  are taken in another order), so the argmax latents agree except at exact ties.
* ``int16`` / ``int8``: weight-only quantisation (symmetric, one scale per output column),
  activations and accumulation in float32; the gathered one-hot rows of z, biases and norms stay
  float32. int8: the weights of one imagined step are ~0.8 MB, all of them ~1.3 MB (L2-resident);
  int16 twice that.

* ``int16_imagination`` (``SplitKernel``): the filter step and the policy's actor in fp32, the
  n-step imagination with int16 weights. The filter is recurrent and its latents are argmaxes, so a
  perturbation above float rounding flips near-tied posterior classes and the flips carry on
  through h; the imagination starts afresh from the filter's latent at every step.

Backends (``BACKENDS``): ``numpy`` (the reference, ``fast_rollout``), ``jit_fp32``, ``jit_int16``,
``jit_int8``, ``jit_int16_imagination``, and the onnxruntime backends ``ort_fp32``, ``ort_int8``
(``ort_kernel``, imported on use).
The accuracy rule that a backend must pass and the measurements: docs/inference_speed.md.

Layout of the packed weights (``_Packed``): ``f32`` (float32: biases, LayerNorm gains / shifts /
eps, one-hot rows, fp32 weights, column scales), ``q8`` (int8 weights), ``lin`` (one row per
linear layer, columns ``_K*``: offsets into those buffers and sizes) and ``mlp`` (one row per
network: first layer row, number of layers including the output layer).
"""
from __future__ import annotations

import os
from typing import List, Optional, Tuple

import numpy as np

try:  # numba comes with PyFlyt (pinned in requirements-core.txt); without it: numpy backend only
    import numba
    from numba import njit
    NUMBA_ERROR: Optional[str] = None
    if numba.config.DISABLE_JIT:
        NUMBA_ERROR = "numba JIT disabled (NUMBA_DISABLE_JIT)"
except ImportError as exc:  # pragma: no cover - numba is a dependency
    numba = None
    NUMBA_ERROR = f"numba not importable: {exc}"

    def njit(*args, **kwargs):  # type: ignore[no-redef]
        return (lambda f: f) if not args or not callable(args[0]) else args[0]

BACKENDS = ("numpy", "jit_fp32", "jit_int16", "jit_int8", "jit_int16_imagination", "ort_fp32", "ort_int8")
ORT_BACKENDS = {"ort_fp32": "fp32", "ort_int8": "int8"}  # backend -> ort_kernel quantisation
REFERENCE_BACKEND = "numpy"
DEFAULT_BACKEND = "numpy"
"""The default backend. On 2026-12-16 only the reference passed the old accuracy rule R1-R3 (jit_fp32
failed R3, the action limit, by a latent flip at float32 rounding; jit_int16 and jit_int8 failed R1,
the score limit). On 2026-12-16, under rule F (float64 truth, the reference's deviation as the noise
floor), jit_fp32 and ort_fp32 pass and the quantised backends fail; on 2026-12-25 jit_int16_imagination
passes too (no faster than jit_fp32 on the VM measured). Whether to switch is the issue owner's
decision (docs/inference_speed.md)."""

# columns of a ``lin`` row
_KIND, _W, _NIN, _NOUT, _SCALE, _BIAS, _ZROWS, _GAIN, _SHIFT, _EPS = range(10)
_LIN_COLS = 10
# rows of ``mlp``
ENC, IMG, PRIOR, POST, ACTOR, DEC, REW, GRU = range(8)
_ALIGN = 64  # bytes: buffers start each array on a cache line

# reassociation / contraction only: sums may be vectorised and FMAs used; NaN and inf keep their
# meaning (the runtime checks predictions for finiteness)
_FASTMATH = {"reassoc", "contract", "nsz", "arcp"}


def available() -> Optional[str]:
    """None when the compiled (numba) backends can run here, else why not."""
    return NUMBA_ERROR


def backend_unavailable(backend: str) -> Optional[str]:
    """None when ``backend`` (one of ``BACKENDS``) can run here, else why not (naming the package)."""
    if backend == REFERENCE_BACKEND:
        return None
    if backend in ORT_BACKENDS:
        from wm_monitor.agent import ort_kernel

        return ort_kernel.available()
    return NUMBA_ERROR


# --------------------------------------------------------------------------- compiled pieces
@njit(cache=True, fastmath=_FASTMATH)
def _linear(f, q, lin, L, X, Z, use_z, Y):
    """Y (B, out) = X (B, in) @ W + b (+ the one-hot rows of Z (B, S) flat indices, -1 = none).

    W is stored transposed, (out, in): each output is one dot product over a contiguous weight row,
    accumulated in registers (a gemv in axpy form loads and stores the output vector for every
    input). Rows are taken as slices indexed from 0, so that the loops vectorise (an index the
    compiler cannot prove non-negative keeps numpy's wraparound check in the loop)."""
    kind, wo, nin, nout = lin[L, _KIND], lin[L, _W], lin[L, _NIN], lin[L, _NOUT]
    nb = X.shape[0]
    bias = f[lin[L, _BIAS]: lin[L, _BIAS] + nout]
    if kind == 0:
        for j in range(nout):
            wr = f[wo + j * nin: wo + (j + 1) * nin]
            for b in range(nb):
                x = X[b]
                acc = np.float32(0.0)
                for i in range(nin):
                    acc += x[i] * wr[i]
                Y[b, j] = acc + bias[j]
    else:
        scale = f[lin[L, _SCALE]: lin[L, _SCALE] + nout]
        for j in range(nout):
            wr8 = q[wo + j * nin: wo + (j + 1) * nin]
            for b in range(nb):
                x = X[b]
                acc = np.float32(0.0)
                for i in range(nin):
                    acc += x[i] * np.float32(wr8[i])
                Y[b, j] = acc * scale[j] + bias[j]
    zo = lin[L, _ZROWS]
    if use_z and zo >= 0:
        for b in range(nb):
            y = Y[b]
            zb = Z[b]
            for k in range(zb.shape[0]):
                idx = zb[k]
                if idx >= 0:
                    zr = f[zo + idx * nout: zo + (idx + 1) * nout]
                    for j in range(nout):
                        y[j] += zr[j]


@njit(cache=True, fastmath=_FASTMATH)
def _norm_silu(f, lin, L, Y):
    """LayerNorm (mean removed again: quantised weights do not keep the folded zero mean) + SiLU."""
    go, so = lin[L, _GAIN], lin[L, _SHIFT]
    eps = f[lin[L, _EPS]]
    n = Y.shape[1]
    for b in range(Y.shape[0]):
        mean = np.float32(0.0)
        for j in range(n):
            mean += Y[b, j]
        mean /= n
        var = np.float32(0.0)
        for j in range(n):
            d = Y[b, j] - mean
            Y[b, j] = d
            var += d * d
        inv = np.float32(1.0) / np.sqrt(var / n + eps)
        for j in range(n):
            y = Y[b, j] * inv * f[go + j] + f[so + j]
            Y[b, j] = y / (np.float32(1.0) + np.exp(-y))


@njit(cache=True, fastmath=_FASTMATH)
def _mlp(f, q, lin, mlp, k, X, Z, use_z, bufa, bufb):
    """Network ``k`` on X (B, in): its layers ping-pong between the flat buffers bufa / bufb
    (B * width each); returns the output view (B, out)."""
    first, count = mlp[k, 0], mlp[k, 1]
    nb = X.shape[0]
    cur = X
    for l in range(count):
        L = first + l
        nout = lin[L, _NOUT]
        view = (bufa if l % 2 == 0 else bufb)[: nb * nout].reshape((nb, nout))
        _linear(f, q, lin, L, cur, Z, use_z and l == 0, view)
        if lin[L, _GAIN] >= 0:
            _norm_silu(f, lin, L, view)
        cur = view
    return cur


@njit(cache=True, fastmath=_FASTMATH)
def _argmax_index(logits, stoch, classes, Z):
    """logits (B, S * C) -> Z (B, S): flat index (class + latent * classes) of each latent's argmax
    (the first maximum, as numpy's argmax)."""
    for b in range(logits.shape[0]):
        for s in range(stoch):
            base = s * classes
            best = logits[b, base]
            arg = 0
            for c in range(1, classes):
                v = logits[b, base + c]
                if v > best:
                    best = v
                    arg = c
            Z[b, s] = base + arg


@njit(cache=True, fastmath=_FASTMATH)
def _gru(f, q, lin, mlp, x, h, Z, gi, gh, out):
    """torch GRUCell (gate order r, z, n): x (B, hidden), h (B, deter) -> out (B, deter); gi, gh
    (B, 3 deter) scratch (``Z``: unused indices, for the linear layers' signature)."""
    ih, hh = mlp[GRU, 0], mlp[GRU, 1]
    _linear(f, q, lin, ih, x, Z, False, gi)
    _linear(f, q, lin, hh, h, Z, False, gh)
    n = h.shape[1]
    one = np.float32(1.0)
    for b in range(h.shape[0]):
        for j in range(n):
            r = one / (one + np.exp(-(gi[b, j] + gh[b, j])))
            u = one / (one + np.exp(-(gi[b, n + j] + gh[b, n + j])))
            c = np.tanh(gi[b, 2 * n + j] + r * gh[b, 2 * n + j])
            out[b, j] = (h[b, j] - c) * u + c


@njit(cache=True, fastmath=_FASTMATH)
def _symexp(x):
    return np.sign(x) * np.expm1(np.abs(x))


@njit(cache=True, fastmath=_FASTMATH)
def _normalise(f, norm_off, obs_dim, x, out):
    """symlog((x - mean) / std) of a raw observation x (obs_dim,) into out (obs_dim,)."""
    for j in range(obs_dim):
        v = (x[j] - f[norm_off + j]) / f[norm_off + obs_dim + j]
        out[j] = np.sign(v) * np.log1p(np.abs(v))


@njit(cache=True, fastmath=_FASTMATH)
def _anchor_input(f, norm_off, obs_dim, cols, offset, x, raw):
    """The actor's input for an imagined state when it reads the anchored prediction, in place:
    x (O,), the decode (symlog of the standardised observation), becomes the normalised decode with
    ``offset`` added to the raw values of the anchored columns ``cols`` (the reference's
    denormalise -> shift -> normalise, ``InferenceKernel._anchored_in``); raw (O,): scratch."""
    for j in range(obs_dim):
        raw[j] = _symexp(x[j]) * f[norm_off + obs_dim + j] + f[norm_off + j]
    for k in range(cols.shape[0]):
        raw[cols[k]] += offset[k]
    _normalise(f, norm_off, obs_dim, raw, x)


@njit(cache=True, fastmath=_FASTMATH)
def _filter_step(f, q, lin, mlp, dims, h, z, action, obs, h_out, z_out):
    """One posterior filter step: h_t = GRU(h, img_in([z, a])), z_t = argmax q(z | h_t, e_t).
    h (deter,), z (S,) flat indices (-1 = zero state), action (A,), obs (O,) raw -> h_out, z_out."""
    deter, stoch, classes, width, obs_dim, norm_off = dims[0], dims[1], dims[2], dims[3], dims[4], dims[5]
    bufa = np.empty(width, np.float32)
    bufb = np.empty(width, np.float32)
    Z = z.reshape((1, stoch))
    e = _mlp(f, q, lin, mlp, IMG, action.reshape((1, action.shape[0])), Z, True, bufa, bufb)
    x = e.copy()
    gi = np.empty((1, 3 * deter), np.float32)
    gh = np.empty((1, 3 * deter), np.float32)
    H = h_out.reshape((1, deter))
    _gru(f, q, lin, mlp, x, h.reshape((1, deter)).copy(), Z, gi, gh, H)
    xn = np.empty((1, obs_dim), np.float32)
    _normalise(f, norm_off, obs_dim, obs, xn[0])
    embed = _mlp(f, q, lin, mlp, ENC, xn, Z, False, bufa, bufb)
    ne = embed.shape[1]
    cat = np.empty((1, deter + ne), np.float32)
    cat[0, :deter] = H[0]
    cat[0, deter:] = embed[0]
    logits = _mlp(f, q, lin, mlp, POST, cat, Z, False, bufa, bufb)
    _argmax_index(logits, stoch, classes, z_out.reshape((1, stoch)))


@njit(cache=True, fastmath=_FASTMATH)
def _act(f, q, lin, mlp, dims, h, obs_in, use_obs, Z, bufa, bufb, action):
    """Actor mean tanh(net([h, z, obs_in])[:A]) into action (A,). h (1, deter), obs_in (1, O)."""
    deter, obs_dim, act_dim = dims[0], dims[4], dims[6]
    if use_obs:
        dense = np.empty((1, deter + obs_dim), np.float32)
        dense[0, :deter] = h[0]
        dense[0, deter:] = obs_in[0]
    else:
        dense = h.copy()
    out = _mlp(f, q, lin, mlp, ACTOR, dense, Z, True, bufa, bufb)
    for j in range(act_dim):
        action[j] = np.tanh(out[0, j])


@njit(cache=True, fastmath=_FASTMATH)
def _act_step(f, q, lin, mlp, dims, h, z, obs, has_obs, action):
    """Actor on a filtered state: h (deter,), z (S,) indices, obs (O,) raw (used when has_obs and
    the actor reads observations; else the decoded observation of (h, z))."""
    deter, stoch, width, obs_dim, norm_off, use_obs = dims[0], dims[1], dims[3], dims[4], dims[5], dims[7]
    bufa = np.empty(width, np.float32)
    bufb = np.empty(width, np.float32)
    H = h.reshape((1, deter))
    Z = z.reshape((1, stoch))
    obs_in = np.empty((1, obs_dim), np.float32)
    if use_obs:
        if has_obs:
            _normalise(f, norm_off, obs_dim, obs, obs_in[0])
        else:
            obs_in[0] = _mlp(f, q, lin, mlp, DEC, H, Z, True, bufa, bufb)[0]
    _act(f, q, lin, mlp, dims, H, obs_in, use_obs == 1, Z, bufa, bufb, action)


@njit(cache=True, fastmath=_FASTMATH)
def _rollout(f, q, lin, mlp, dims, h0, z0, first, has_first, start_obs, has_start, n, acols, aoffset,
             obs_out, rew_out, act_out):
    """The n-step imagination of ``InferenceKernel.rollout`` for one start state.

    h0 (deter,), z0 (S,) flat indices; first (A,) the action a_t when has_first; start_obs (O,) raw
    when has_start; acols (K,) the anchored columns the actor reads shifted by aoffset (K,) (K = 0:
    the bare decode). Writes obs_out (n, O) raw, rew_out (n,), act_out (n, A)."""
    deter, stoch, classes, width, obs_dim, norm_off, act_dim, use_obs = (
        dims[0], dims[1], dims[2], dims[3], dims[4], dims[5], dims[6], dims[7])
    bins_off = dims[8]
    bufa = np.empty(n * width, np.float32)
    bufb = np.empty(n * width, np.float32)
    hs = np.empty((n, deter), np.float32)
    zs = np.empty((n, stoch), np.int64)
    dec = np.empty((n, obs_dim), np.float32)
    gi = np.empty((1, 3 * deter), np.float32)
    gh = np.empty((1, 3 * deter), np.float32)
    obs_in = np.empty((1, obs_dim), np.float32)
    anchor_raw = np.empty(obs_dim, np.float32)  # scratch of _anchor_input, allocated once per rollout
    action = np.empty(act_dim, np.float32)
    H = h0.reshape((1, deter)).copy()
    Z = z0.reshape((1, stoch)).copy()
    for step in range(n):
        if step == 0 and has_first:
            action[:] = first
        elif step == 0:
            if use_obs:
                if has_start:
                    _normalise(f, norm_off, obs_dim, start_obs, obs_in[0])
                else:
                    obs_in[0] = _mlp(f, q, lin, mlp, DEC, H, Z, True, bufa, bufb)[0]
            _act(f, q, lin, mlp, dims, H, obs_in, use_obs == 1, Z, bufa, bufb, action)
        else:
            if use_obs:
                # the actor reads the decoded state: that is the prediction for this step, kept
                d = _mlp(f, q, lin, mlp, DEC, H, Z, True, bufa, bufb)
                dec[step - 1] = d[0]
                obs_in[0] = d[0]
                if acols.shape[0]:
                    _anchor_input(f, norm_off, obs_dim, acols, aoffset, obs_in[0], anchor_raw)
            _act(f, q, lin, mlp, dims, H, obs_in, use_obs == 1, Z, bufa, bufb, action)
        e = _mlp(f, q, lin, mlp, IMG, action.reshape((1, act_dim)), Z, True, bufa, bufb)
        x = e.copy()
        _gru(f, q, lin, mlp, x, H.copy(), Z, gi, gh, H)
        logits = _mlp(f, q, lin, mlp, PRIOR, H, Z, False, bufa, bufb)
        _argmax_index(logits, stoch, classes, Z)
        hs[step] = H[0]
        zs[step] = Z[0]
        act_out[step] = action
    # heads batched over the n predicted states (one pass over each head's weights)
    if use_obs:
        d = _mlp(f, q, lin, mlp, DEC, hs[n - 1:], zs[n - 1:], True, bufa, bufb)
        dec[n - 1] = d[0]
    else:
        dec[:] = _mlp(f, q, lin, mlp, DEC, hs, zs, True, bufa, bufb)
    for i in range(n):
        for j in range(obs_dim):
            obs_out[i, j] = _symexp(dec[i, j]) * f[norm_off + obs_dim + j] + f[norm_off + j]
    logits = _mlp(f, q, lin, mlp, REW, hs, zs, True, bufa, bufb)
    nbins = logits.shape[1]
    for i in range(n):
        top = logits[i, 0]
        for k in range(1, nbins):
            top = max(top, logits[i, k])
        num = np.float32(0.0)
        den = np.float32(0.0)
        for k in range(nbins):
            p = np.exp(logits[i, k] - top)
            num += p * f[bins_off + k]
            den += p
        rew_out[i] = _symexp(num / den)


# --------------------------------------------------------------------------- packing
class _Packer:
    def __init__(self, quantise: Optional[type]) -> None:
        self.quantise = quantise  # None (fp32), np.int8 or np.int16
        self.qmax = 0 if quantise is None else np.iinfo(quantise).max
        self.f: List[np.ndarray] = []
        self.q: List[np.ndarray] = []
        self.f_size = 0
        self.q_size = 0
        self.lin: List[List[int]] = []

    def add_f(self, arr: np.ndarray) -> int:
        pad = (-self.f_size) % (_ALIGN // 4)
        if pad:
            self.f.append(np.zeros(pad, np.float32))
            self.f_size += pad
        off = self.f_size
        flat = np.ascontiguousarray(arr, np.float32).ravel()
        self.f.append(flat)
        self.f_size += flat.size
        return off

    def add_q(self, arr: np.ndarray) -> int:
        pad = (-self.q_size) % _ALIGN
        if pad:
            self.q.append(np.zeros(pad, self.quantise))
            self.q_size += pad
        off = self.q_size
        flat = np.ascontiguousarray(arr, self.quantise).ravel()
        self.q.append(flat)
        self.q_size += flat.size
        return off

    def linear(self, weight: np.ndarray, bias: np.ndarray, z_rows: Optional[np.ndarray] = None,
               norm: Optional[Tuple[np.ndarray, np.ndarray, float]] = None) -> int:
        """weight (in, out) of the dense inputs (stored transposed); z_rows (S * C, out) of the
        one-hot inputs."""
        weight = np.asarray(weight, np.float64)
        row = [0] * _LIN_COLS
        row[_NIN], row[_NOUT] = weight.shape
        if self.quantise is not None:
            scale = np.abs(weight).max(0) / self.qmax
            scale[scale == 0.0] = 1.0
            row[_KIND] = 1
            row[_W] = self.add_q(np.clip(np.rint(weight / scale), -self.qmax, self.qmax).astype(self.quantise).T)
            row[_SCALE] = self.add_f(scale)
        else:
            row[_W] = self.add_f(weight.T)
            row[_SCALE] = -1
        row[_BIAS] = self.add_f(bias)
        row[_ZROWS] = -1 if z_rows is None else self.add_f(z_rows)
        row[_GAIN] = row[_SHIFT] = row[_EPS] = -1
        if norm is not None:
            row[_GAIN] = self.add_f(norm[0])
            row[_SHIFT] = self.add_f(norm[1])
            row[_EPS] = self.add_f(np.array([norm[2]]))
        self.lin.append(row)
        return len(self.lin) - 1

    def mlp(self, net, out_columns: Optional[int] = None) -> Tuple[int, int]:
        """A ``fast_rollout._MLP`` -> (first row, layer count)."""
        first = len(self.lin)
        for layer in net.layers:
            self.linear(layer.weight, layer.bias, layer.z_rows, (layer.gain, layer.shift, layer.eps))
        if net.out_weight is not None:
            w, b = net.out_weight, net.out_bias
            if out_columns is not None:
                w, b = w[:, :out_columns], b[:out_columns]
            self.linear(w, b)
        return first, len(self.lin) - first


def one_hot_indices(z: np.ndarray, stoch: int, classes: int) -> np.ndarray:
    """One-hot z (S * C,) -> flat indices (S,); a latent with no class set (the zero state) -> -1.
    Raises ValueError for a z that is not one-hot (a soft z: use the numpy kernel)."""
    grid = np.asarray(z, np.float32).reshape(stoch, classes)
    hot = grid.argmax(-1)
    on = grid[np.arange(stoch), hot]
    if not (np.all((on == 1.0) | (on == 0.0)) and np.count_nonzero(grid) == np.count_nonzero(on)):
        raise ValueError("z is not one-hot")
    return np.where(on == 1.0, hot + np.arange(stoch) * classes, -1).astype(np.int64)


class IndexedKernel:
    """What the compiled kernels (numba, onnxruntime) share: latents as class indices and the
    batched rollout as one ``rollout_index`` per start state, the actor on a normalised observation
    as ``act_index`` on the raw one. Subclasses call ``__init__(ref)`` and define ``act_index`` and
    ``rollout_index``."""

    def __init__(self, ref) -> None:
        """The sizes every compiled kernel reads from the reference kernel ``ref`` it is built from."""
        self.ref = ref
        self.stoch, self.classes, self.act_dim = ref.stoch, ref.classes, ref.act_dim
        self.use_obs = ref.use_obs
        self.deter = ref.gru.size
        self.obs_dim = ref.obs_mean.size

    def indices(self, z: np.ndarray) -> np.ndarray:
        """One-hot z (S * C,) -> flat indices (S,) (:func:`one_hot_indices`)."""
        return one_hot_indices(z, self.stoch, self.classes)

    def onehot(self, index: np.ndarray) -> np.ndarray:
        """Flat indices -> one-hot, as the reference kernel."""
        return self.ref.onehot(index)

    def normalise(self, obs: np.ndarray) -> np.ndarray:
        """Raw observation -> the model's input, as the reference kernel."""
        return self.ref.normalise(obs)

    def act_index(self, h: np.ndarray, z_index: np.ndarray, obs: Optional[np.ndarray]) -> np.ndarray:
        raise NotImplementedError

    def rollout_index(self, h: np.ndarray, z_index: np.ndarray, first_action: Optional[np.ndarray], n: int,
                      start_obs: Optional[np.ndarray] = None, actor_offset: Optional[np.ndarray] = None
                      ) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        raise NotImplementedError

    def act(self, h: np.ndarray, obs_in: Optional[np.ndarray], z: Optional[np.ndarray] = None,
            z_index: Optional[np.ndarray] = None) -> np.ndarray:
        """As ``InferenceKernel.act`` for a single state (``obs_in`` normalised: used as given)."""
        zi = self.indices(z) if z_index is None else np.asarray(z_index, np.int64)
        if obs_in is None:
            return self.act_index(h, zi, None)
        # the compiled call normalises a raw observation; invert the caller's normalisation
        raw = np.sign(obs_in) * np.expm1(np.abs(obs_in)) * self.ref.obs_std + self.ref.obs_mean
        return self.act_index(h, zi, raw.astype(np.float32))

    def rollout(self, h: np.ndarray, z: np.ndarray, first_action: Optional[np.ndarray], n: int,
                start_obs: Optional[np.ndarray] = None, actor_offset: Optional[np.ndarray] = None
                ) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """As ``InferenceKernel.rollout``: 1-D (one state) or batched (K, .) inputs; z one-hot."""
        if np.ndim(h) == 1:
            return self.rollout_index(h, self.indices(z), first_action, n, start_obs, actor_offset)
        k = h.shape[0]
        obs = np.empty((n, k, self.obs_dim), np.float32)
        rew = np.empty((n, k), np.float32)
        act = np.empty((n, k, self.act_dim), np.float32)
        for i in range(k):
            o, r, a = self.rollout_index(h[i], self.indices(z[i]),
                                         None if first_action is None else first_action[i], n,
                                         None if start_obs is None else start_obs[i],
                                         None if actor_offset is None else actor_offset[i])
            obs[:, i], rew[:, i], act[:, i] = o, r, a
        return obs, rew, act


class JitKernel(IndexedKernel):
    """The compiled counterpart of ``fast_rollout.InferenceKernel`` (same methods the agent uses),
    built from it (its folded weights). ``quantise``: None (fp32 weights), np.int8 or np.int16
    (weight-only quantisation, see the module doc)."""

    def __init__(self, ref, quantise: Optional[type] = None) -> None:
        if NUMBA_ERROR is not None:
            raise RuntimeError(f"compiled inference unavailable: {NUMBA_ERROR}")
        super().__init__(ref)
        self.quantise = quantise
        p = _Packer(quantise)
        mlp = np.zeros((8, 2), np.int64)
        mlp[ENC] = p.mlp(ref.encoder)
        mlp[IMG] = p.mlp(ref.img_in)
        mlp[PRIOR] = p.mlp(ref.prior)
        mlp[POST] = p.mlp(ref.post)
        mlp[ACTOR] = p.mlp(ref.actor, out_columns=self.act_dim)  # the mean half only
        mlp[DEC] = p.mlp(ref.decoder)
        mlp[REW] = p.mlp(ref.reward)
        g = ref.gru
        mlp[GRU] = (p.linear(g.w_ih, g.b_ih), p.linear(g.w_hh, g.b_hh))
        norm_off = p.add_f(np.concatenate([ref.obs_mean, ref.obs_std]))
        bins_off = p.add_f(ref.bins)
        self.lin = np.asarray(p.lin, np.int64)
        self.mlp = mlp
        self.f = np.concatenate(p.f) if p.f else np.zeros(1, np.float32)
        self.q = np.concatenate(p.q) if p.q else np.zeros(_ALIGN, np.int8)  # int8 or int16
        width = int(self.lin[:, _NOUT].max())
        self.dims = np.array([self.deter, self.stoch, self.classes, width, self.obs_dim, norm_off,
                              self.act_dim, int(self.use_obs), bins_off], np.int64)
        self._no_obs = np.zeros(self.obs_dim, np.float32)
        self._no_action = np.zeros(self.act_dim, np.float32)
        self._actor_cols = np.ascontiguousarray(ref.actor_anchor_cols, np.int64)

    @property
    def weight_bytes(self) -> int:
        """Bytes of the packed weights (both buffers)."""
        return int(self.f.nbytes + self.q.nbytes)

    # ------------------------------------------------------------------ the agent's calls
    def filter_step(self, h: np.ndarray, z_index: np.ndarray, action: np.ndarray, obs: np.ndarray
                    ) -> Tuple[np.ndarray, np.ndarray]:
        """(h_{t-1}, z_{t-1} indices, a_{t-1}, x_t raw) -> (h_t, z_t indices)."""
        h_out = np.empty(self.deter, np.float32)
        z_out = np.empty(self.stoch, np.int64)
        _filter_step(self.f, self.q, self.lin, self.mlp, self.dims, np.ascontiguousarray(h, np.float32),
                     np.ascontiguousarray(z_index, np.int64), np.ascontiguousarray(action, np.float32),
                     np.ascontiguousarray(obs, np.float32), h_out, z_out)
        return h_out, z_out

    def act_index(self, h: np.ndarray, z_index: np.ndarray, obs: Optional[np.ndarray]) -> np.ndarray:
        """Actor mean (A,) of (h, z indices); ``obs``: the raw observation (None: decoded)."""
        action = np.empty(self.act_dim, np.float32)
        _act_step(self.f, self.q, self.lin, self.mlp, self.dims, np.ascontiguousarray(h, np.float32),
                  np.ascontiguousarray(z_index, np.int64),
                  self._no_obs if obs is None else np.ascontiguousarray(obs, np.float32), obs is not None,
                  action)
        return action

    def rollout_index(self, h: np.ndarray, z_index: np.ndarray, first_action: Optional[np.ndarray], n: int,
                      start_obs: Optional[np.ndarray] = None, actor_offset: Optional[np.ndarray] = None
                      ) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One start state (h (deter,), z indices (S,)) -> obs (n, O), reward (n,), action (n, A).
        ``actor_offset``: the base step's reconstruction error on the anchored columns
        (``InferenceKernel.anchor_shift``), required when the actor reads the anchored prediction."""
        offset = np.zeros(0, np.float32)
        if self._actor_cols.size:
            if actor_offset is None:
                raise ValueError("an actor reading the anchored prediction (model.actor_anchored_input) "
                                 "needs actor_offset, the start state's anchor shift (Agent passes it)")
            offset = np.ascontiguousarray(actor_offset, np.float32)
            if offset.shape != (self._actor_cols.size,):
                raise ValueError(f"actor_offset must have shape ({self._actor_cols.size},), got {offset.shape}")
        obs = np.empty((n, self.obs_dim), np.float32)
        rew = np.empty(n, np.float32)
        act = np.empty((n, self.act_dim), np.float32)
        _rollout(self.f, self.q, self.lin, self.mlp, self.dims, np.ascontiguousarray(h, np.float32),
                 np.ascontiguousarray(z_index, np.int64),
                 self._no_action if first_action is None else np.ascontiguousarray(first_action, np.float32),
                 first_action is not None,
                 self._no_obs if start_obs is None else np.ascontiguousarray(start_obs, np.float32),
                 start_obs is not None, int(n), self._actor_cols, offset, obs, rew, act)
        return obs, rew, act


class SplitKernel(IndexedKernel):
    """fp32 where the agent's state is carried from step to step (the filter step, the policy's
    actor), quantised weights in the n-step imagination, which starts afresh from the filter's latent
    every step. Measured on a nominal flight of the shipped model (2026-12-25,
    docs/inference_speed.md): int16 weights in the filter flip 5 % of the posterior latents (in 41 %
    of the states) and move the h = 1 predictions 0.5 nominal MADs; in the imagination alone, from
    the same latents, 0.004."""

    def __init__(self, ref, quantise: type) -> None:
        super().__init__(ref)
        self.exact = JitKernel(ref)
        self.imagination = JitKernel(ref, quantise=quantise)

    @property
    def weight_bytes(self) -> int:
        """Bytes of both packed weight sets."""
        return self.exact.weight_bytes + self.imagination.weight_bytes

    def filter_step(self, h: np.ndarray, z_index: np.ndarray, action: np.ndarray, obs: np.ndarray
                    ) -> Tuple[np.ndarray, np.ndarray]:
        """As :meth:`JitKernel.filter_step`, in fp32."""
        return self.exact.filter_step(h, z_index, action, obs)

    def act_index(self, h: np.ndarray, z_index: np.ndarray, obs: Optional[np.ndarray]) -> np.ndarray:
        """As :meth:`JitKernel.act_index`, in fp32 (the action the vehicle flies)."""
        return self.exact.act_index(h, z_index, obs)

    def rollout_index(self, h: np.ndarray, z_index: np.ndarray, first_action: Optional[np.ndarray], n: int,
                      start_obs: Optional[np.ndarray] = None, actor_offset: Optional[np.ndarray] = None
                      ) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """As :meth:`JitKernel.rollout_index`, with the quantised weights."""
        return self.imagination.rollout_index(h, z_index, first_action, n, start_obs, actor_offset)


def make_kernel(ref, backend: str):
    """The kernel of ``backend`` (``BACKENDS``) from the reference kernel ``ref``."""
    if backend == "numpy":
        return ref
    if ref.actor_anchor_cols.size and backend in ORT_BACKENDS:
        raise RuntimeError(f"inference backend {backend!r} does not implement an actor that reads the "
                           "anchored prediction (model.actor_anchored_input): use 'numpy' or a 'jit_' backend")
    if backend == "jit_fp32":
        return JitKernel(ref)
    if backend == "jit_int16":
        return JitKernel(ref, quantise=np.int16)
    if backend == "jit_int8":
        return JitKernel(ref, quantise=np.int8)
    if backend == "jit_int16_imagination":
        return SplitKernel(ref, quantise=np.int16)
    if backend in ORT_BACKENDS:
        from wm_monitor.agent.ort_kernel import OrtKernel

        return OrtKernel(ref, quantise=ORT_BACKENDS[backend])
    raise ValueError(f"inference backend must be one of {list(BACKENDS)}, got {backend!r}")


def env_backend() -> Optional[str]:
    """``WM_MONITOR_INFERENCE`` if set (benchmarks, tests), else None."""
    value = os.environ.get("WM_MONITOR_INFERENCE", "").strip()
    return value or None


__all__ = ["BACKENDS", "DEFAULT_BACKEND", "ORT_BACKENDS", "REFERENCE_BACKEND", "JitKernel", "SplitKernel",
           "available", "backend_unavailable", "make_kernel"]
