//! The vendored tract-core patch (vendor/tract-core/PATCH.md): its AVX-512 depthwise 3x3,
//! pointwise, 1D and patchify convolutions and the ReLU they fold in, checked against a plain
//! convolution written here, on ONNX graphs built in memory. Shapes cover what the kernels
//! special-case: row tails and 16-lane chunks, stride 2's even-column loads, padding on each
//! side, channel tiles of 8, 4 and 1, taps reaching past the row, patchify rows that leave a
//! remainder, a max that must not fold
//! (max with 0.5; a second reader). On a machine without AVX-512F the same graphs check
//! upstream's paths, and the plan must not hold the patch's ops.

use tract_onnx::pb::{
    attribute_proto::AttributeType, tensor_proto::DataType, tensor_shape_proto::dimension,
    tensor_shape_proto::Dimension, type_proto, AttributeProto, GraphProto, ModelProto, NodeProto,
    OperatorSetIdProto, TensorProto, TensorShapeProto, TypeProto, ValueInfoProto,
};
use tract_onnx::prelude::*;

/// Deterministic values in [-1, 1).
fn values(n: usize, seed: u64) -> Vec<f32> {
    let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    (0..n)
        .map(|_| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect()
}

fn ints(name: &str, v: &[i64]) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        r#type: AttributeType::Ints as i32,
        ints: v.to_vec(),
        ..Default::default()
    }
}

fn int(name: &str, v: i64) -> AttributeProto {
    AttributeProto { name: name.into(), r#type: AttributeType::Int as i32, i: v, ..Default::default() }
}

/// A float graph input of a fixed shape.
fn input(name: &str, dims: &[usize]) -> ValueInfoProto {
    let dim = dims
        .iter()
        .map(|&d| Dimension { value: Some(dimension::Value::DimValue(d as i64)), ..Default::default() })
        .collect();
    let tensor =
        type_proto::Tensor { elem_type: DataType::Float as i32, shape: Some(TensorShapeProto { dim }) };
    ValueInfoProto {
        name: name.into(),
        r#type: Some(TypeProto { value: Some(type_proto::Value::TensorType(tensor)), ..Default::default() }),
        ..Default::default()
    }
}

fn tensor(name: &str, dims: &[usize], data: Vec<f32>) -> TensorProto {
    TensorProto {
        name: name.into(),
        dims: dims.iter().map(|&d| d as i64).collect(),
        data_type: DataType::Float as i32,
        float_data: data,
        ..Default::default()
    }
}

/// One convolution case: NCHW input `[1, c_in, h, w]`, `c_out` filters of `k x k` in `group`
/// groups, then optionally `max(y, floor)` (a ReLU at 0), and optionally a second output
/// reading the convolution itself.
#[derive(Clone, Copy, Debug)]
struct Case {
    c_in: usize,
    c_out: usize,
    group: usize,
    h: usize,
    w: usize,
    k: usize,
    stride: usize,
    /// top, left, bottom, right
    pads: [usize; 4],
    bias: bool,
    floor: Option<f32>,
    second_reader: bool,
    /// A Conv1d: input `[1, c_in, w]`, kernel `[k]`, pads `[left, right]` (`h` is 1, the
    /// top and bottom pads 0).
    one_d: bool,
}

impl Case {
    fn dw(c: usize, h: usize, w: usize, stride: usize, pads: [usize; 4]) -> Case {
        Case {
            c_in: c,
            c_out: c,
            group: c,
            h,
            w,
            k: 3,
            stride,
            pads,
            bias: true,
            floor: Some(0.0),
            second_reader: false,
            one_d: false,
        }
    }

    /// A Conv1d of `k` taps, `pad` zeros on each side (as the torque CNN's).
    fn conv1d(c_in: usize, c_out: usize, w: usize, k: usize, pads: [usize; 2]) -> Case {
        Case { k, pads: [0, pads[0], 0, pads[1]], one_d: true, ..Case::pw(c_in, c_out, 1, w) }
    }

    fn kernel_hw(&self) -> (usize, usize) {
        if self.one_d {
            (1, self.k)
        } else {
            (self.k, self.k)
        }
    }

    fn input_dims(&self) -> Vec<usize> {
        if self.one_d {
            vec![1, self.c_in, self.w]
        } else {
            vec![1, self.c_in, self.h, self.w]
        }
    }

    fn output_dims(&self) -> Vec<usize> {
        let (oh, ow) = self.out_hw();
        if self.one_d {
            vec![1, self.c_out, ow]
        } else {
            vec![1, self.c_out, oh, ow]
        }
    }

    fn pw(c_in: usize, c_out: usize, h: usize, w: usize) -> Case {
        Case {
            c_in,
            c_out,
            group: 1,
            h,
            w,
            k: 1,
            stride: 1,
            pads: [0; 4],
            bias: true,
            floor: Some(0.0),
            second_reader: false,
            one_d: false,
        }
    }

    fn out_hw(&self) -> (usize, usize) {
        let [t, l, b, r] = self.pads;
        let (kh, kw) = self.kernel_hw();
        ((self.h + t + b - kh) / self.stride + 1, (self.w + l + r - kw) / self.stride + 1)
    }

    fn model(&self, weights: &[f32], bias: &[f32]) -> ModelProto {
        let mut conv_inputs = vec!["x".to_string(), "w".to_string()];
        let mut w_dims = vec![self.c_out, self.c_in / self.group, self.k, self.k];
        if self.one_d {
            w_dims.pop();
        }
        let mut initializer = vec![tensor("w", &w_dims, weights.to_vec())];
        if self.bias {
            conv_inputs.push("b".into());
            initializer.push(tensor("b", &[self.c_out], bias.to_vec()));
        }
        let [t, l, b, r] = self.pads.map(|p| p as i64);
        let (k, s) = (self.k as i64, self.stride as i64);
        let attribute = if self.one_d {
            vec![
                ints("kernel_shape", &[k]),
                ints("strides", &[s]),
                ints("pads", &[l, r]),
                int("group", self.group as i64),
            ]
        } else {
            vec![
                ints("kernel_shape", &[k, k]),
                ints("strides", &[s, s]),
                ints("pads", &[t, l, b, r]),
                int("group", self.group as i64),
            ]
        };
        let mut nodes = vec![NodeProto {
            input: conv_inputs,
            output: vec!["y".into()],
            name: "conv".into(),
            op_type: "Conv".into(),
            attribute,
            ..Default::default()
        }];
        let mut outputs = vec![];
        if let Some(floor) = self.floor {
            initializer.push(tensor("floor", &[], vec![floor]));
            nodes.push(NodeProto {
                input: vec!["y".into(), "floor".into()],
                output: vec!["z".into()],
                name: "max".into(),
                op_type: "Max".into(),
                ..Default::default()
            });
            outputs.push("z");
        } else {
            outputs.push("y");
        }
        if self.second_reader && self.floor.is_some() {
            outputs.push("y");
        }
        ModelProto {
            ir_version: 8,
            opset_import: vec![OperatorSetIdProto { domain: String::new(), version: 17 }],
            graph: Some(GraphProto {
                node: nodes,
                name: "case".into(),
                initializer,
                input: vec![input("x", &self.input_dims())],
                output: outputs
                    .iter()
                    .map(|o| ValueInfoProto { name: o.to_string(), ..Default::default() })
                    .collect(),
                ..Default::default()
            }),
            ..Default::default()
        }
    }

    /// The convolution by its definition (zero padding), then the max.
    fn reference(&self, x: &[f32], wt: &[f32], bias: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let (oh, ow) = self.out_hw();
        let (kh, kw) = self.kernel_hw();
        let (ipg, opg) = (self.c_in / self.group, self.c_out / self.group);
        let mut y = vec![0f32; self.c_out * oh * ow];
        for o in 0..self.c_out {
            let g = o / opg;
            for oy in 0..oh {
                for ox in 0..ow {
                    let mut sum = if self.bias { bias[o] as f64 } else { 0.0 };
                    for i in 0..ipg {
                        let ci = g * ipg + i;
                        for ky in 0..kh {
                            for kx in 0..kw {
                                let iy = (oy * self.stride + ky) as isize - self.pads[0] as isize;
                                let ix = (ox * self.stride + kx) as isize - self.pads[1] as isize;
                                if iy < 0 || ix < 0 || iy >= self.h as isize || ix >= self.w as isize {
                                    continue;
                                }
                                let xv = x[(ci * self.h + iy as usize) * self.w + ix as usize] as f64;
                                let wv = wt[((o * ipg + i) * kh + ky) * kw + kx] as f64;
                                sum += xv * wv;
                            }
                        }
                    }
                    y[(o * oh + oy) * ow + ox] = sum as f32;
                }
            }
        }
        let z = match self.floor {
            Some(f) => y.iter().map(|v| v.max(f)).collect(),
            None => y.clone(),
        };
        (z, y)
    }
}

/// Runs `case` through tract's optimised plan; returns the op names of the plan and whether
/// every output matched the reference.
fn check(case: Case, seed: u64) -> Vec<String> {
    let x = values(case.c_in * case.h * case.w, seed);
    let (kh, kw) = case.kernel_hw();
    let wt = values(case.c_out * case.c_in / case.group * kh * kw, seed + 1);
    let bias = values(case.c_out, seed + 2);
    let plan = tract_onnx::onnx()
        .model_for_proto_model(&case.model(&wt, &bias))
        .and_then(|m| m.into_optimized())
        .unwrap_or_else(|e| panic!("{case:?}: {e:?}"));
    let ops: Vec<String> = plan.nodes().iter().map(|n| n.op.name().to_string()).collect();
    let runnable = plan.into_runnable().unwrap();
    let input = Tensor::from_shape(&case.input_dims(), &x).unwrap();
    let outputs = runnable.run(tvec!(input.into())).unwrap_or_else(|e| panic!("{case:?}: {e:?}"));
    let (z, y) = case.reference(&x, &wt, &bias);
    let wants: Vec<&Vec<f32>> =
        if case.second_reader && case.floor.is_some() { vec![&z, &y] } else { vec![&z] };
    assert_eq!(outputs.len(), wants.len(), "{case:?}");
    for (got, want) in outputs.iter().zip(wants) {
        assert_eq!(got.shape(), case.output_dims().as_slice(), "{case:?}");
        let got: Vec<f32> = got.to_plain_array_view::<f32>().unwrap().iter().copied().collect();
        for (ix, (g, w)) in got.iter().zip(want).enumerate() {
            assert!(
                (g - w).abs() <= 1e-4 * (1.0 + w.abs()),
                "{case:?} at {ix}: tract {g}, reference {w} (plan {ops:?})"
            );
        }
    }
    ops
}

fn has_avx512() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// On a CPU with AVX-512F, a case that ends in a ReLU has it folded into the patch's op: no
/// max is left in the plan.
fn assert_relu_folded(case: Case, ops: &[String]) {
    if has_avx512() && case.floor.is_some() {
        assert!(
            !ops.iter().any(|o| o.starts_with("OptMax")),
            "{case:?}: the ReLU was not folded in: {ops:?}"
        );
    }
}

#[test]
fn depthwise_3x3_matches_the_definition_on_every_shape_class() {
    let mut cases = vec![];
    for &(h, w) in
        &[(1, 1), (2, 3), (7, 5), (6, 10), (12, 20), (23, 40), (45, 80), (5, 17), (4, 33), (3, 64), (3, 65)]
    {
        for stride in [1, 2] {
            cases.push(Case::dw(3, h, w, stride, [1, 1, 1, 1]));
        }
    }
    // Padding on one side, none, two: SSD exports pad (1,1,1,1), other exporters differ.
    cases.push(Case::dw(5, 9, 18, 2, [0, 0, 1, 1]));
    cases.push(Case::dw(5, 9, 18, 1, [0, 0, 0, 0]));
    cases.push(Case::dw(2, 8, 19, 1, [2, 2, 2, 2]));
    cases.push(Case::dw(2, 8, 19, 2, [2, 1, 0, 2]));
    // Wider than the kernel's 256-point rows: the generic walk, the ReLU still applied.
    cases.push(Case::dw(2, 3, 300, 1, [1, 1, 1, 1]));
    cases.push(Case { floor: None, ..Case::dw(4, 11, 37, 1, [1, 1, 1, 1]) });
    cases.push(Case { bias: false, ..Case::dw(4, 11, 37, 2, [1, 1, 1, 1]) });
    for (ix, case) in cases.into_iter().enumerate() {
        let ops = check(case, 100 + ix as u64);
        assert!(ops.iter().any(|o| o == "DepthWiseConv"), "{case:?}: {ops:?}");
        assert_relu_folded(case, &ops);
    }
}

#[test]
fn pointwise_matches_the_definition_on_every_tile_shape() {
    let mut cases = vec![];
    // Channel tiles of 8, 4 and 1 and their mixes; pixel tails of 1..47 and full 48s.
    for &(c_in, c_out) in &[(1, 1), (3, 5), (8, 8), (13, 20), (64, 24), (32, 48), (7, 13)] {
        for &(h, w) in &[(1, 1), (1, 15), (4, 4), (1, 17), (1, 47), (6, 8), (7, 7), (23, 40)] {
            cases.push(Case::pw(c_in, c_out, h, w));
        }
    }
    cases.push(Case { floor: None, ..Case::pw(16, 12, 5, 9) });
    cases.push(Case { bias: false, ..Case::pw(16, 12, 5, 9) });
    for (ix, case) in cases.into_iter().enumerate() {
        let ops = check(case, 500 + ix as u64);
        assert_eq!(ops.iter().any(|o| o == "RowConv"), has_avx512(), "{case:?}: {ops:?}");
        assert_relu_folded(case, &ops);
    }
}

#[test]
fn conv1d_matches_the_definition_with_taps_and_padding() {
    let mut cases = vec![];
    // The torque CNN's shapes (7 -> 64 -> 64 -> 64, 40 steps, kernel 3, pad 1) and around them:
    // other tap counts, one-sided and no padding, rows shorter than a vector and than the taps.
    for &(c_in, c_out) in &[(7, 64), (64, 64), (5, 3), (9, 12)] {
        for &(w, k, pads) in &[
            (40, 3, [1, 1]),
            (33, 5, [2, 2]),
            (17, 3, [0, 0]),
            (48, 2, [1, 0]),
            (3, 7, [3, 3]),
            (50, 8, [0, 7]),
        ] {
            cases.push(Case::conv1d(c_in, c_out, w, k, pads));
        }
    }
    cases.push(Case { floor: None, ..Case::conv1d(8, 8, 40, 3, [1, 1]) });
    cases.push(Case { bias: false, ..Case::conv1d(8, 8, 40, 3, [1, 1]) });
    for (ix, case) in cases.into_iter().enumerate() {
        let ops = check(case, 700 + ix as u64);
        assert_eq!(ops.iter().any(|o| o == "RowConv"), has_avx512(), "{case:?}: {ops:?}");
    }
}

#[test]
fn patchify_matches_the_definition() {
    let mut cases = vec![];
    // The SSD's stem (4x4 at stride 4, 3 -> 24) and around it: rows that leave a remainder
    // (floored away), rows shorter than a tile, other kernels, channel tiles of 8, 4 and 1.
    for &(c_in, c_out, k) in &[(3, 24, 4), (3, 5, 2), (4, 13, 4), (1, 8, 3), (16, 4, 2)] {
        for &(h, w) in &[(180, 320), (9, 10), (4, 4), (13, 203), (8, 17)] {
            if h >= k && w >= k {
                cases.push(Case { k, stride: k, ..Case::pw(c_in, c_out, h, w) });
            }
        }
    }
    cases.push(Case { k: 4, stride: 4, floor: None, ..Case::pw(3, 8, 16, 64) });
    for (ix, case) in cases.into_iter().enumerate() {
        let ops = check(case, 800 + ix as u64);
        assert_eq!(ops.iter().any(|o| o == "PatchifyConv"), has_avx512(), "{case:?}: {ops:?}");
        assert_relu_folded(case, &ops);
    }
}

#[test]
fn a_max_that_is_not_a_relu_alone_is_not_folded_in() {
    for case in [
        Case { floor: Some(0.5), ..Case::pw(8, 8, 6, 8) },
        Case { floor: Some(0.5), ..Case::dw(4, 6, 8, 1, [1, 1, 1, 1]) },
        Case { second_reader: true, ..Case::pw(8, 8, 6, 8) },
        Case { second_reader: true, ..Case::dw(4, 6, 8, 1, [1, 1, 1, 1]) },
    ] {
        let ops = check(case, 900);
        assert!(ops.iter().any(|o| o.starts_with("OptMax")), "{case:?}: the max is gone: {ops:?}");
    }
}
