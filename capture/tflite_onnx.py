"""A small TFLite -> ONNX converter for the convolutional pose models we ship.

The MediaPipe BlazePose models store fp16 weights, many of them sparse (the DENSIFY op), and
run in NHWC. ``convert(tflite_bytes)`` returns an ``onnx.ModelProto`` that takes and returns
the same tensors (same names' order, NHWC, float32) as the TFLite model:

- constants are folded at conversion time: DENSIFY (TFLite's sparse format: per-dimension
  DENSE or CSR metadata) and DEQUANTIZE (fp16, or int8/uint8 with scale and zero point)
  become float32 initialisers;
- rank-4 activations are kept NCHW inside the graph; a Transpose is inserted only where a
  layout-free op (RESHAPE, CONCATENATION on rank < 4, graph outputs) needs NHWC order;
- supported: exactly what the BlazePose models use, each checked by the agreement test:
  CONV_2D, DEPTHWISE_CONV_2D, ADD, PAD, RESHAPE, CONCATENATION (rank < 4), DEPTH_TO_SPACE,
  RESIZE_BILINEAR, MAX_POOL_2D, LOGISTIC, DENSIFY and DEQUANTIZE (fp16), with no fused
  activation or a fused RELU6.

Anything else raises ``ValueError`` naming the op and its index. The semantics follow the
TFLite reference kernels (``tensorflow/lite/kernels/internal/reference``): SAME padding puts
the odd pixel after, bilinear resize with ``half_pixel_centers`` samples at
(out + 0.5) / scale - 0.5 clamped to the edge, DEPTH_TO_SPACE is ONNX's DCR order.
Tested against the TFLite interpreter (``ai-edge-litert``) in ``tests/test_pose.py``.
"""

from __future__ import annotations

import numpy as np

_ACTIVATIONS = {0: None, 3: "relu6"}  # TFLite ActivationFunctionType codes we convert
_TFLITE_DTYPES = {0: np.float32, 1: np.float16, 2: np.int32, 3: np.uint8, 4: np.int64, 9: np.int8, 7: np.int16}
_NHWC_TO_NCHW = (0, 3, 1, 2)
_NCHW_TO_NHWC = (0, 2, 3, 1)


def _op_names():
    from tflite.BuiltinOperator import BuiltinOperator

    return {v: k for k, v in vars(BuiltinOperator).items() if not k.startswith("_")}


def _options(op, cls):
    table = op.BuiltinOptions()
    opts = cls()
    opts.Init(table.Bytes, table.Pos)
    return opts


def _index_vector(dim_meta, which: str) -> np.ndarray:
    """CSR segments or indices of one DimensionMetadata (Int32 / Uint16 / Uint8 vectors)."""
    import tflite

    kind = getattr(dim_meta, f"Array{which}Type")()
    table = getattr(dim_meta, f"Array{which}")()
    cls = {1: tflite.Int32Vector, 2: tflite.Uint16Vector, 3: tflite.Uint8Vector}.get(kind)
    if cls is None:
        raise ValueError(f"sparse tensor: unsupported {which} vector type {kind}")
    vec = cls()
    vec.Init(table.Bytes, table.Pos)
    return vec.ValuesAsNumpy().astype(np.int64)


def densify(values: np.ndarray, shape, sparsity) -> np.ndarray:
    """Dense array from TFLite's sparse storage (``SparsityParameters``).

    Each traversed dimension is DENSE (all ``dense_size`` entries) or SPARSE_CSR (segments
    per parent position, indices = coordinates). Block maps are not used by our models and
    raise; the traversal order may be any permutation of the dimensions.
    """
    order = sparsity.TraversalOrderAsNumpy().astype(int) if sparsity.TraversalOrderLength() else np.arange(len(shape))
    if sparsity.BlockMapLength():
        raise ValueError("sparse tensor with a block map: not supported")
    if sparsity.DimMetadataLength() != len(order):
        raise ValueError("sparse tensor: dimension metadata does not match the traversal order")
    coords = np.zeros((1, 0), np.int64)  # coordinates per element at the current level
    positions = np.zeros(1, np.int64)  # position id per element, indexes the next level's segments
    for level in range(len(order)):
        meta = sparsity.DimMetadata(level)
        if meta.Format() == 0:  # DENSE
            size = meta.DenseSize()
            child = np.arange(size)
            coords = np.concatenate([np.repeat(coords, size, axis=0), np.tile(child, len(positions))[:, None]], axis=1)
            positions = (positions[:, None] * size + child[None, :]).reshape(-1)
        else:  # SPARSE_CSR
            segments, indices = _index_vector(meta, "Segments"), _index_vector(meta, "Indices")
            starts, stops = segments[positions], segments[positions + 1]
            counts = stops - starts
            parent = np.repeat(np.arange(len(positions)), counts)
            positions = np.concatenate([np.arange(a, b) for a, b in zip(starts, stops)]) if counts.sum() else parent
            coords = np.concatenate([coords[parent], indices[positions][:, None]], axis=1)
    if len(positions) != values.size:
        raise ValueError(f"sparse tensor: {values.size} stored values for {len(positions)} positions")
    dense = np.zeros(tuple(int(s) for s in shape), values.dtype)
    index = [None] * len(order)
    for level, dim in enumerate(order):
        index[dim] = coords[:, level]
    dense[tuple(index)] = values.reshape(-1)[positions]
    return dense


class _Converter:
    def __init__(self, buffer: bytes):
        import onnx  # noqa: F401  (fail early with the import error)
        import tflite

        self.tfl = tflite
        self.model = tflite.Model.GetRootAsModel(buffer, 0)
        if self.model.SubgraphsLength() != 1:
            raise ValueError(f"expected one subgraph, found {self.model.SubgraphsLength()}")
        self.graph = self.model.Subgraphs(0)
        self.names = _op_names()
        self.nodes, self.initializers = [], []
        self.consts: dict[int, np.ndarray] = {}  # tflite tensor index -> folded value (native layout)
        self.layout: dict[int, str] = {}  # tflite tensor index -> "nchw" | "native"
        self.cache: dict[tuple, str] = {}
        self.counter = 0

    # -- tensors -------------------------------------------------------------------------------
    def tensor(self, index):
        return self.graph.Tensors(index)

    def shape(self, index):
        t = self.tensor(index)
        return tuple(int(s) for s in t.ShapeAsNumpy()) if t.ShapeLength() else ()

    def raw_constant(self, index):
        t = self.tensor(index)
        buf = self.model.Buffers(t.Buffer())
        if buf is None or buf.DataLength() == 0:
            return None
        dtype = _TFLITE_DTYPES.get(t.Type())
        if dtype is None:
            raise ValueError(f"tensor {t.Name().decode()}: unsupported type {t.Type()}")
        data = np.frombuffer(buf.DataAsNumpy().tobytes(), dtype=dtype)
        if t.Sparsity() is not None:
            return densify(data, self.shape(index), t.Sparsity())
        return data.reshape(self.shape(index))

    def constant(self, index):
        if index not in self.consts:
            value = self.raw_constant(index)
            if value is None:
                return None
            self.consts[index] = value
        return self.consts[index]

    def fresh(self, stem):
        self.counter += 1
        return f"{stem}_{self.counter}"

    def name(self, index):
        return f"t{index}"

    def init(self, array, stem="const"):
        import onnx.numpy_helper

        name = self.fresh(stem)
        self.initializers.append(onnx.numpy_helper.from_array(np.ascontiguousarray(array), name))
        return name

    def node(self, op_type, inputs, outputs=None, **attrs):
        import onnx.helper

        outputs = outputs or [self.fresh(op_type.lower())]
        self.nodes.append(onnx.helper.make_node(op_type, inputs, outputs, **attrs))
        return outputs[0]

    def as_layout(self, index, want: str) -> str:
        """ONNX name of tflite tensor ``index`` in layout ``want`` (rank-4 only differ)."""
        if self.constant(index) is not None:
            raise ValueError(f"tensor {self.tensor(index).Name().decode()}: a constant data operand is not supported")
        have = self.layout[index]
        if have == want or len(self.shape(index)) != 4:
            return self.name(index)
        key = ("transpose", index, want)
        if key not in self.cache:
            perm = _NHWC_TO_NCHW if want == "nchw" else _NCHW_TO_NHWC
            self.cache[key] = self.node("Transpose", [self.name(index)], perm=list(perm))
        return self.cache[key]

    def activation(self, x: str, fused: int, out: str) -> str:
        kind = _ACTIVATIONS.get(fused, "unknown")
        if kind is None:
            return self.node("Identity", [x], [out])
        if kind == "relu6":
            return self.node("Clip", [x, self.init(np.float32(0.0)), self.init(np.float32(6.0))], [out])
        raise ValueError(f"unsupported fused activation (TFLite code {fused})")

    # -- ops -----------------------------------------------------------------------------------
    def explicit_pads(self, padding, in_hw, kernel_hw, strides, dilations):
        if padding == 1:  # VALID
            return [0, 0, 0, 0]
        before, after = [], []
        for size, k, s, d in zip(in_hw, kernel_hw, strides, dilations):
            out = -(-size // s)
            total = max((out - 1) * s + (k - 1) * d + 1 - size, 0)
            before.append(total // 2)
            after.append(total - total // 2)
        return before + after

    def convert_op(self, i, op):
        code = self.model.OperatorCodes(op.OpcodeIndex())
        kind = self.names.get(max(code.BuiltinCode(), code.DeprecatedBuiltinCode()), "?")
        ins = [op.Inputs(j) for j in range(op.InputsLength())]
        outs = [op.Outputs(j) for j in range(op.OutputsLength())]
        out = outs[0]
        tfl = self.tfl
        if kind == "DENSIFY":
            self.consts[out] = self.constant(ins[0])
            return
        if kind == "DEQUANTIZE":
            value = self.constant(ins[0])
            if value is None:
                raise ValueError(f"op {i} DEQUANTIZE of a non-constant tensor: not supported")
            if value.dtype != np.float16:
                raise ValueError(f"op {i} DEQUANTIZE of {value.dtype} (quantized) weights: not supported")
            self.consts[out] = value.astype(np.float32)
            return
        name = self.name(out)
        if kind in ("CONV_2D", "DEPTHWISE_CONV_2D"):
            depthwise = kind == "DEPTHWISE_CONV_2D"
            opts = _options(op, tfl.DepthwiseConv2DOptions if depthwise else tfl.Conv2DOptions)
            weight = self.constant(ins[1])
            if weight is None:
                raise ValueError(f"op {i} {kind}: weights are not constant")
            weight = weight.astype(np.float32)
            in_shape = self.shape(ins[0])
            if depthwise:  # [1, kh, kw, C*M] -> [C*M, 1, kh, kw]
                w = weight.transpose(3, 0, 1, 2)
                group = in_shape[3]
            else:  # [O, kh, kw, I] -> [O, I, kh, kw]
                w = weight.transpose(0, 3, 1, 2)
                group = 1
            strides = [opts.StrideH(), opts.StrideW()]
            dil = [opts.DilationHFactor(), opts.DilationWFactor()]
            pads = self.explicit_pads(opts.Padding(), in_shape[1:3], weight.shape[1:3], strides, dil)
            inputs = [self.as_layout(ins[0], "nchw"), self.init(w, "weight")]
            if len(ins) > 2 and ins[2] >= 0:
                inputs.append(self.init(self.constant(ins[2]).astype(np.float32), "bias"))
            y = self.node(
                "Conv",
                inputs,
                kernel_shape=list(weight.shape[1:3]),
                strides=strides,
                dilations=dil,
                pads=pads,
                group=group,
            )
            self.activation(y, opts.FusedActivationFunction(), name)
            self.layout[out] = "nchw"
        elif kind == "ADD":
            opts = _options(op, tfl.AddOptions)
            rank = max(len(self.shape(t)) for t in ins)
            want = "nchw" if rank == 4 and self._any_nchw(ins) else "native"
            y = self.node("Add", [self.as_layout(t, want) for t in ins])
            self.activation(y, opts.FusedActivationFunction(), name)
            self.layout[out] = want
        elif kind == "PAD":
            paddings = self.constant(ins[1])
            if paddings is None:
                raise ValueError(f"op {i} PAD: paddings are not constant")
            paddings = np.asarray(paddings, np.int64).reshape(-1, 2)
            want = "nchw" if len(paddings) == 4 else "native"
            if want == "nchw":
                paddings = paddings[list(_NHWC_TO_NCHW)]
            pads = self.init(np.concatenate([paddings[:, 0], paddings[:, 1]]).astype(np.int64), "pads")
            self.node("Pad", [self.as_layout(ins[0], want), pads], [name], mode="constant")
            self.layout[out] = want
        elif kind == "RESHAPE":
            shape = self.init(np.array(self.shape(out), np.int64), "shape")
            self.node("Reshape", [self.as_layout(ins[0], "native"), shape], [name])
            self.layout[out] = "native"
        elif kind == "CONCATENATION":
            opts = _options(op, tfl.ConcatenationOptions)
            rank = len(self.shape(out))
            if rank == 4:
                raise ValueError(f"op {i} CONCATENATION of rank-4 tensors: not supported")
            y = self.node("Concat", [self.as_layout(t, "native") for t in ins], axis=opts.Axis() % rank)
            self.activation(y, opts.FusedActivationFunction(), name)
            self.layout[out] = "native"
        elif kind == "DEPTH_TO_SPACE":
            opts = _options(op, tfl.DepthToSpaceOptions)
            self.node("DepthToSpace", [self.as_layout(ins[0], "nchw")], [name], blocksize=opts.BlockSize(), mode="DCR")
            self.layout[out] = "nchw"
        elif kind == "RESIZE_BILINEAR":
            opts = _options(op, tfl.ResizeBilinearOptions)
            n, _, _, c = self.shape(ins[0])
            h, w = (int(v) for v in self.constant(ins[1]))
            mode = (
                "align_corners" if opts.AlignCorners() else ("half_pixel" if opts.HalfPixelCenters() else "asymmetric")
            )
            sizes = self.init(np.array([n, c, h, w], np.int64), "sizes")
            self.node(
                "Resize",
                [self.as_layout(ins[0], "nchw"), "", "", sizes],
                [name],
                mode="linear",
                coordinate_transformation_mode=mode,
            )
            self.layout[out] = "nchw"
        elif kind == "MAX_POOL_2D":
            opts = _options(op, tfl.Pool2DOptions)
            kernel = [opts.FilterHeight(), opts.FilterWidth()]
            strides = [opts.StrideH(), opts.StrideW()]
            pads = self.explicit_pads(opts.Padding(), self.shape(ins[0])[1:3], kernel, strides, [1, 1])
            y = self.node("MaxPool", [self.as_layout(ins[0], "nchw")], kernel_shape=kernel, strides=strides, pads=pads)
            self.activation(y, opts.FusedActivationFunction(), name)
            self.layout[out] = "nchw"
        elif kind == "LOGISTIC":
            want = self.layout[ins[0]]
            self.node("Sigmoid", [self.as_layout(ins[0], want)], [name])
            self.layout[out] = want
        else:
            raise ValueError(f"op {i}: TFLite op {kind} is not supported by this converter")

    def _any_nchw(self, ins):
        return any(self.layout.get(t) == "nchw" for t in ins)

    def run(self, opset: int):
        import onnx
        import onnx.helper

        graph_inputs = []
        for j in range(self.graph.InputsLength()):
            index = self.graph.Inputs(j)
            self.layout[index] = "native"
            graph_inputs.append(
                onnx.helper.make_tensor_value_info(
                    self.tensor(index).Name().decode(), onnx.TensorProto.FLOAT, list(self.shape(index))
                )
            )
            self.node("Identity", [self.tensor(index).Name().decode()], [self.name(index)])
        for i in range(self.graph.OperatorsLength()):
            self.convert_op(i, self.graph.Operators(i))
        graph_outputs = []
        for j in range(self.graph.OutputsLength()):
            index = self.graph.Outputs(j)
            out_name = self.tensor(index).Name().decode()
            self.node("Identity", [self.as_layout(index, "native")], [out_name])
            graph_outputs.append(
                onnx.helper.make_tensor_value_info(out_name, onnx.TensorProto.FLOAT, list(self.shape(index)))
            )
        graph = onnx.helper.make_graph(self.nodes, "converted", graph_inputs, graph_outputs, self.initializers)
        model = onnx.helper.make_model(
            graph, opset_imports=[onnx.helper.make_opsetid("", opset)], producer_name="muscleplan.capture"
        )
        model.ir_version = min(model.ir_version, 8)
        onnx.checker.check_model(model)
        return model


def convert(tflite_bytes: bytes, *, opset: int = 17):
    """``onnx.ModelProto`` equivalent to the single-subgraph float TFLite model given as bytes."""
    return _Converter(tflite_bytes).run(opset)
