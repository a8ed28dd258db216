"""onnxruntime inference: the arithmetic of :mod:`fast_rollout` as ONNX graphs, one session run per call.

The graphs are built with ``onnx.helper`` from the reference kernel's folded weights (the same
numbers ``fast_rollout.InferenceKernel`` and ``jit_kernel.JitKernel`` use: LayerNorm centring folded
into the weights, the one-hot z split off as gathered rows, the actor's mean half only):

* ``filter``  (h_{t-1}, z_{t-1} indices, a_{t-1}, x_t raw) -> (h_t, z_t indices): img_in + GRU +
  encoder + posterior argmax;
* ``act``     the actor mean on a filtered state (from the raw observation, or from the decoded one);
* ``rollout`` the n-step imagination of ``InferenceKernel.rollout``, unrolled (n fixed per graph, built
  on first use for each n), the reward head (and, for an actor without observation input, the
  decoder) batched over the n predicted states after the latent loop: one ``session.run`` per
  prediction.

A latent index of -1 (the zero state before the first filter step) gathers a row of zeros: every
one-hot block has one zero row appended, which ONNX's Gather reaches with index -1.

Precisions (``QUANTISATIONS``): ``fp32`` (float32 weights; the reference's numbers up to float32
rounding in another summation order) and ``int8`` (onnxruntime's dynamic quantisation,
``quantize_dynamic``: int8 weights per output column (7-bit on a CPU without VNNI: ``cpu_has_vnni``),
activations quantised to uint8 per call,
integer products accumulated in int32; only MatMul weights are quantised, the gathered one-hot rows,
biases and norms stay float32). Sessions run single-threaded (intra-op and inter-op 1): the nodes
share a small CPU.

onnxruntime and onnx are pinned in requirements-core.txt; without them the ``ort_*`` backends raise
RuntimeError naming the package (:func:`available`). Accuracy rule and measurements:
docs/inference_speed.md.
"""
from __future__ import annotations

import logging
import tempfile
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from wm_monitor.agent.jit_kernel import IndexedKernel

try:  # pinned in requirements-core.txt
    import onnx
    from onnx import TensorProto, helper, numpy_helper
    import onnxruntime as ort
    ORT_ERROR: Optional[str] = None
except ImportError as exc:  # pragma: no cover - pinned dependency
    onnx = helper = numpy_helper = ort = None  # type: ignore[assignment]
    TensorProto = None  # type: ignore[assignment]
    ORT_ERROR = f"onnxruntime / onnx not importable ({exc}); install the pins of requirements-core.txt"

QUANTISATIONS = ("fp32", "int8")
OPSET = 17  # LayerNormalization
# one thread per session: the policy and world-model nodes each get one core's share
THREADS = 1
# ops whose constant weights the int8 backend quantises (Gather of the one-hot rows stays float32)
QUANTISED_OPS = ["MatMul"]
# the networks whose first layers read the same z (one shared gather of their one-hot rows): at an
# imagined step the decoder, the actor and img_in; the reward head (batched after the loop) alone
Z_GROUPS = (("dec", "actor", "img"), ("rew",))
ORT_LOG_ERRORS_ONLY = 3  # onnxruntime's severity levels: 0 verbose, 1 info, 2 warning, 3 error


def available() -> Optional[str]:
    """None when the onnxruntime backends can run here, else why not (naming the package)."""
    return ORT_ERROR


def cpu_has_vnni(cpuinfo: str = "/proc/cpuinfo") -> bool:
    """Whether this CPU has VNNI (``avx512_vnni`` / ``avx_vnni``). Without it onnxruntime's u8 x s8
    kernel sums pairs of products in int16, which 8-bit weights can saturate (2 * 255 * 127 > 32767),
    so the int8 backend quantises weights to 7 bits there (``reduce_range``, as onnxruntime advises):
    no pair can saturate. A CPU whose flags cannot be read counts as without (the safe side)."""
    try:
        text = Path(cpuinfo).read_text(encoding="utf-8", errors="replace")
    except OSError:
        return False
    flags = next((line.split(":", 1)[1].split() for line in text.splitlines() if line.startswith("flags")), [])
    return "avx512_vnni" in flags or "avx_vnni" in flags

class _GraphBuilder:
    """Nodes and initialisers of one ONNX graph; weights registered once by name."""

    def __init__(self) -> None:
        self.nodes: List[object] = []
        self.inits: Dict[str, object] = {}
        self._count = 0

    def const(self, name: str, value: np.ndarray) -> str:
        if name not in self.inits:
            self.inits[name] = numpy_helper.from_array(np.ascontiguousarray(value), name)
        return name

    def op(self, kind: str, inputs: Sequence[str], outputs: int = 1, **attrs) -> object:
        """Append a node; returns its output name (or a list of ``outputs`` names)."""
        self._count += 1
        names = [f"{kind.lower()}_{self._count}_{i}" for i in range(outputs)]
        self.nodes.append(helper.make_node(kind, list(inputs), names, name=names[0], **attrs))
        return names[0] if outputs == 1 else names

    def model(self, inputs: List[object], outputs: List[object], name: str) -> object:
        graph = helper.make_graph(self.nodes, name, inputs, outputs, list(self.inits.values()))
        model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)])
        return model


class _Nets:
    """Emits the reference kernel's networks into a :class:`_GraphBuilder` (weights shared by name)."""

    def __init__(self, g: _GraphBuilder, ref) -> None:
        self.g, self.ref = g, ref
        self.stoch, self.classes, self.act_dim = ref.stoch, ref.classes, ref.act_dim
        self.deter, self.obs_dim = ref.gru.size, ref.obs_mean.size
        n = self.deter
        self._consts = {"offsets": (np.arange(self.stoch) * self.classes).astype(np.int64),
                        "zsum_axes": np.array([1], np.int64), "last_axis": np.array([-1], np.int64),
                        "one": np.array(1.0, np.float32), "obs_mean": ref.obs_mean, "obs_std": ref.obs_std,
                        "logit_shape": np.array([-1, self.stoch, self.classes], np.int64),
                        "gru_split": np.array([n, n, n], np.int64)}

        self._first_layers = {"img": ref.img_in.layers[0], "actor": ref.actor.layers[0],
                              "dec": ref.decoder.layers[0], "rew": ref.reward.layers[0]}
        self._z_parts: Dict[Tuple[str, Tuple[str, ...]], Dict[str, str]] = {}

    def c(self, name: str) -> str:
        """A shared constant of the graph (registered on first use)."""
        return self.g.const(name, self._consts[name])

    def linear(self, name: str, x: str, weight: np.ndarray, bias: np.ndarray,
               z_rows: Optional[np.ndarray], z: Optional[str]) -> str:
        """x @ weight + bias (+ the gathered one-hot rows of z, bias folded in: :meth:`z_part`)."""
        g = self.g
        y = g.op("MatMul", [x, g.const(f"{name}.w", weight)])
        if z_rows is not None and z is not None:
            return g.op("Add", [y, self.z_part(name.split(".")[0], z)])
        return g.op("Add", [y, g.const(f"{name}.b", bias)])

    def z_part(self, net: str, z: str) -> str:
        """bias + sum of the one-hot rows of z (B, S) for the first layer of network ``net``.

        The networks that read the same z at an imagined step (``Z_GROUPS``) share one Gather and
        one ReduceSum over a table with their columns side by side, split afterwards. Each table row
        carries bias / S (every latent contributes one row), and one row of bias / S alone is
        appended, which index -1 (no class set) reaches."""
        group = next(grp for grp in Z_GROUPS if net in grp)
        key = (z, group)
        if key not in self._z_parts:
            g, s = self.g, self.stoch
            layers = [self._first_layers[m] for m in group]
            table = np.concatenate([np.concatenate([l.z_rows, np.zeros((1, l.z_rows.shape[1]), np.float32)])
                                    + (l.bias / s)[None] for l in layers], axis=1).astype(np.float32)
            gathered = g.op("Gather", [g.const("ztable." + "+".join(group), table), z])  # (B, S, sum out)
            total = g.op("ReduceSum", [gathered, self.c("zsum_axes")], keepdims=0)
            if len(group) == 1:
                parts = [total]
            else:
                sizes = np.array([l.z_rows.shape[1] for l in layers], np.int64)
                parts = g.op("Split", [total, g.const("zsplit." + "+".join(group), sizes)],
                             outputs=len(group), axis=1)
            self._z_parts[key] = dict(zip(group, parts))
        return self._z_parts[key][net]

    def mlp(self, name: str, net, x: str, z: Optional[str] = None, out_columns: Optional[int] = None) -> str:
        """``fast_rollout._MLP`` ``net`` on x (B, in); z (B, S) flat indices for its one-hot block."""
        g = self.g
        for i, layer in enumerate(net.layers):
            y = self.linear(f"{name}.{i}", x, layer.weight, layer.bias, layer.z_rows, z if i == 0 else None)
            y = g.op("LayerNormalization", [y, g.const(f"{name}.{i}.gain", layer.gain),
                                            g.const(f"{name}.{i}.shift", layer.shift)],
                     axis=-1, epsilon=float(layer.eps))
            x = g.op("Mul", [y, g.op("Sigmoid", [y])])
        if net.out_weight is None:
            return x
        w, b = net.out_weight, net.out_bias
        if out_columns is not None:
            w, b = w[:, :out_columns], b[:out_columns]
        return self.linear(f"{name}.out", x, np.ascontiguousarray(w), np.ascontiguousarray(b), None, None)

    def gru(self, x: str, h: str) -> str:
        """torch GRUCell (gate order r, z, n)."""
        g, cell = self.g, self.ref.gru
        gi = self.linear("gru.ih", x, cell.w_ih, cell.b_ih, None, None)
        gh = self.linear("gru.hh", h, cell.w_hh, cell.b_hh, None, None)
        ir, iz, in_ = g.op("Split", [gi, self.c("gru_split")], outputs=3, axis=1)
        hr, hz, hn = g.op("Split", [gh, self.c("gru_split")], outputs=3, axis=1)
        r = g.op("Sigmoid", [g.op("Add", [ir, hr])])
        u = g.op("Sigmoid", [g.op("Add", [iz, hz])])
        c = g.op("Tanh", [g.op("Add", [in_, g.op("Mul", [r, hn])])])
        return g.op("Add", [g.op("Mul", [g.op("Sub", [h, c]), u]), c])  # (1 - u) c + u h

    def argmax_index(self, logits: str) -> str:
        """logits (B, S * C) -> flat indices (B, S) of each latent's first maximum."""
        g = self.g
        grid = g.op("Reshape", [logits, self.c("logit_shape")])
        return g.op("Add", [g.op("ArgMax", [grid], axis=2, keepdims=0), self.c("offsets")])

    def normalise(self, x: str) -> str:
        """symlog((x - mean) / std)."""
        g = self.g
        v = g.op("Div", [g.op("Sub", [x, self.c("obs_mean")]), self.c("obs_std")])
        return g.op("Mul", [g.op("Sign", [v]), g.op("Log", [g.op("Add", [g.op("Abs", [v]), self.c("one")])])])

    def symexp(self, x: str) -> str:
        g = self.g
        return g.op("Mul", [g.op("Sign", [x]), g.op("Sub", [g.op("Exp", [g.op("Abs", [x])]), self.c("one")])])

    def decode(self, h: str, z: str) -> str:
        return self.mlp("dec", self.ref.decoder, h, z)

    def act(self, h: str, z: str, obs_in: Optional[str]) -> str:
        """Actor mean tanh(net([h, z, obs_in])[:A]); obs_in normalised (None: no observation input)."""
        g = self.g
        dense = h if obs_in is None else g.op("Concat", [h, obs_in], axis=1)
        return g.op("Tanh", [self.mlp("actor", self.ref.actor, dense, z, out_columns=self.act_dim)])

    def sequence(self, h: str, z: str, action: str) -> str:
        return self.gru(self.mlp("img", self.ref.img_in, action, z), h)

    def reward(self, h: str, z: str) -> str:
        """Expected reward (B,) of the two-hot head: symexp(softmax(logits) @ bins)."""
        g = self.g
        probs = g.op("Softmax", [self.mlp("rew", self.ref.reward, h, z)], axis=-1)
        # a product and a sum, not a MatMul: the bins stay float32 under int8 quantisation
        expected = g.op("ReduceSum", [g.op("Mul", [probs, g.const("bins", self.ref.bins)]), self.c("last_axis")],
                        keepdims=0)
        return self.symexp(expected)


def _tensor(name: str, dtype: int, shape: Sequence[int]) -> object:
    return helper.make_tensor_value_info(name, dtype, list(shape))


class OrtKernel(IndexedKernel):
    """The onnxruntime counterpart of ``fast_rollout.InferenceKernel`` (the methods the agent uses, as
    ``jit_kernel.JitKernel``), built from the reference kernel ``ref`` (its folded weights).
    ``quantise``: "fp32" or "int8" (see the module doc)."""

    def __init__(self, ref, quantise: str = "fp32") -> None:
        if ORT_ERROR is not None:
            raise RuntimeError(f"onnxruntime inference unavailable: {ORT_ERROR}")
        if quantise not in QUANTISATIONS:
            raise ValueError(f"quantise must be one of {list(QUANTISATIONS)}, got {quantise!r}")
        super().__init__(ref)
        self.quantise = quantise
        self._sessions: Dict[Tuple, object] = {}
        self._no_action = np.zeros((1, self.act_dim), np.float32)

    # ------------------------------------------------------------------ graphs
    def _inputs(self, names: Sequence[str]) -> List[object]:
        shapes = {"h": (TensorProto.FLOAT, (1, self.deter)), "z": (TensorProto.INT64, (1, self.stoch)),
                  "action": (TensorProto.FLOAT, (1, self.act_dim)), "obs": (TensorProto.FLOAT, (1, self.obs_dim))}
        return [_tensor(n, *shapes[n]) for n in names]

    def _filter_model(self) -> object:
        g = _GraphBuilder()
        nets = _Nets(g, self.ref)
        h = nets.sequence("h", "z", "action")
        embed = nets.mlp("enc", self.ref.encoder, nets.normalise("obs"))
        z = nets.argmax_index(nets.mlp("post", self.ref.post, g.op("Concat", [h, embed], axis=1)))
        g.nodes.append(helper.make_node("Identity", [h], ["h_out"]))
        g.nodes.append(helper.make_node("Identity", [z], ["z_out"]))
        return g.model(self._inputs(["h", "z", "action", "obs"]),
                       [_tensor("h_out", TensorProto.FLOAT, (1, self.deter)),
                        _tensor("z_out", TensorProto.INT64, (1, self.stoch))], "filter")

    def _first_obs_in(self, nets: _Nets, h: str, z: str, has_obs: bool) -> Optional[str]:
        """The actor's observation input at a filtered state (None: the actor reads none)."""
        if not self.use_obs:
            return None
        return nets.normalise("obs") if has_obs else nets.decode(h, z)

    def _act_model(self, has_obs: bool) -> object:
        g = _GraphBuilder()
        nets = _Nets(g, self.ref)
        action = nets.act("h", "z", self._first_obs_in(nets, "h", "z", has_obs))
        g.nodes.append(helper.make_node("Identity", [action], ["action_out"]))
        inputs = ["h", "z"] + (["obs"] if has_obs and self.use_obs else [])
        return g.model(self._inputs(inputs), [_tensor("action_out", TensorProto.FLOAT, (1, self.act_dim))], "act")

    def _rollout_model(self, n: int, has_first: bool, has_start: bool) -> object:
        """The n-step imagination, unrolled (as ``InferenceKernel.rollout``)."""
        g = _GraphBuilder()
        nets = _Nets(g, self.ref)
        h, z = "h", "z"
        hs, zs, decoded, actions = [], [], [], []
        for step in range(n):
            if step == 0 and has_first:
                action = "action"
            elif step == 0:
                action = nets.act(h, z, self._first_obs_in(nets, h, z, has_start))
            elif self.use_obs:
                # the actor reads the decoded state: that is the prediction for this step, kept
                decoded.append(nets.decode(h, z))
                action = nets.act(h, z, decoded[-1])
            else:
                action = nets.act(h, z, None)
            h = nets.sequence(h, z, action)
            z = nets.argmax_index(nets.mlp("prior", self.ref.prior, h))
            hs.append(h)
            zs.append(z)
            actions.append(action)
        h_all = g.op("Concat", hs, axis=0)  # (n, deter)
        z_all = g.op("Concat", zs, axis=0)  # (n, S)
        if self.use_obs:
            decoded.append(nets.decode(hs[-1], zs[-1]))
            dec = g.op("Concat", decoded, axis=0)
        else:  # heads batched over the n predicted states
            dec = nets.decode(h_all, z_all)
        obs = g.op("Add", [g.op("Mul", [nets.symexp(dec), nets.c("obs_std")]), nets.c("obs_mean")])
        g.nodes.append(helper.make_node("Identity", [obs], ["obs_out"]))
        g.nodes.append(helper.make_node("Identity", [nets.reward(h_all, z_all)], ["reward_out"]))
        g.nodes.append(helper.make_node("Concat", actions, ["action_out"], axis=0))
        inputs = ["h", "z"] + (["action"] if has_first else []) + \
            (["obs"] if not has_first and has_start and self.use_obs else [])
        return g.model(self._inputs(inputs), [_tensor("obs_out", TensorProto.FLOAT, (n, self.obs_dim)),
                                              _tensor("reward_out", TensorProto.FLOAT, (n,)),
                                              _tensor("action_out", TensorProto.FLOAT, (n, self.act_dim))],
                       "rollout")

    def _session(self, key: Tuple) -> object:
        """The session of graph ``key`` (built, quantised and loaded on first use)."""
        session = self._sessions.get(key)
        if session is None:
            kind = key[0]
            model = (self._filter_model() if kind == "filter" else
                     self._act_model(*key[1:]) if kind == "act" else self._rollout_model(*key[1:]))
            onnx.checker.check_model(model)
            data = model.SerializeToString()
            if self.quantise == "int8":
                data = self._quantised(model)
            options = ort.SessionOptions()
            options.intra_op_num_threads = THREADS
            options.inter_op_num_threads = THREADS
            options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
            options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
            options.add_session_config_entry("session.intra_op.allow_spinning", "0")
            options.log_severity_level = ORT_LOG_ERRORS_ONLY
            session = ort.InferenceSession(data, options, providers=["CPUExecutionProvider"])
            self._sessions[key] = session
        return session

    @staticmethod
    def _quantised(model: object) -> bytes:
        """onnxruntime's dynamic int8 quantisation of the MatMul weights (per output column)."""
        from onnxruntime.quantization import QuantType, quantize_dynamic

        quiet = logging.getLogger()  # the quantiser advises pre-processing on the root logger
        level = quiet.level
        quiet.setLevel(logging.ERROR)
        with tempfile.TemporaryDirectory() as tmp:
            src, dst = Path(tmp) / "fp32.onnx", Path(tmp) / "int8.onnx"
            onnx.save(model, str(src))
            try:
                quantize_dynamic(str(src), str(dst), op_types_to_quantize=QUANTISED_OPS, per_channel=True,
                                 weight_type=QuantType.QInt8, reduce_range=not cpu_has_vnni())
            finally:
                quiet.setLevel(level)
            return dst.read_bytes()

    def _row(self, x: np.ndarray, dtype: type) -> np.ndarray:
        return np.ascontiguousarray(x, dtype).reshape(1, -1)

    # ------------------------------------------------------------------ the agent's calls
    def filter_step(self, h: np.ndarray, z_index: np.ndarray, action: np.ndarray, obs: np.ndarray
                    ) -> Tuple[np.ndarray, np.ndarray]:
        """(h_{t-1}, z_{t-1} indices, a_{t-1}, x_t raw) -> (h_t, z_t indices)."""
        h_out, z_out = self._session(("filter",)).run(None, {
            "h": self._row(h, np.float32), "z": self._row(z_index, np.int64),
            "action": self._row(action, np.float32), "obs": self._row(obs, np.float32)})
        return h_out[0], z_out[0]

    def act_index(self, h: np.ndarray, z_index: np.ndarray, obs: Optional[np.ndarray]) -> np.ndarray:
        """Actor mean (A,) of (h, z indices); ``obs``: the raw observation (None: decoded)."""
        has_obs = obs is not None and self.use_obs
        feed = {"h": self._row(h, np.float32), "z": self._row(z_index, np.int64)}
        if has_obs:
            feed["obs"] = self._row(obs, np.float32)
        return self._session(("act", has_obs)).run(None, feed)[0][0]

    def rollout_index(self, h: np.ndarray, z_index: np.ndarray, first_action: Optional[np.ndarray], n: int,
                      start_obs: Optional[np.ndarray] = None, actor_offset: Optional[np.ndarray] = None
                      ) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One start state (h (deter,), z indices (S,)) -> obs (n, O), reward (n,), action (n, A).
        No actor reading the anchored prediction here (``jit_kernel.make_kernel`` refuses it)."""
        if actor_offset is not None:
            raise ValueError("the onnxruntime kernel has no actor that reads the anchored prediction")
        has_first = first_action is not None
        has_start = not has_first and start_obs is not None and self.use_obs
        feed = {"h": self._row(h, np.float32), "z": self._row(z_index, np.int64)}
        if has_first:
            feed["action"] = self._row(first_action, np.float32)
        if has_start:
            feed["obs"] = self._row(start_obs, np.float32)
        obs, rew, act = self._session(("rollout", int(n), has_first, has_start)).run(None, feed)
        return obs, rew, act


__all__ = ["ORT_ERROR", "OrtKernel", "QUANTISATIONS", "available"]
