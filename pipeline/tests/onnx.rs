//! The model detector on tiny ONNX models the tests build: a YOLO-style grid detector of
//! bright squares (a strided mean, a sigmoid, constant box grids, concatenated into rows), a
//! model with a free input size, one with an output in no YOLO layout, and a file that is no
//! model.

#![cfg(feature = "onnx")]

use std::path::Path;
use std::sync::Arc;

use image::GrayImage;
use prost::Message as _;
use swarmtopo_pipeline::Params;
use swarmtopo_pipeline::onnx::OnnxModel;
use swarmtopo_pipeline::vision::DetectorKind;
use tract_onnx::pb::{
    AttributeProto, GraphProto, ModelProto, NodeProto, OperatorSetIdProto, TensorProto,
    TensorShapeProto, TypeProto, ValueInfoProto, tensor_shape_proto, type_proto,
};

const FLOAT: i32 = 1;
const INT64: i32 = 7;
/// The model's input side and grid cell, model pixels.
const SIDE: i64 = 64;
const CELL: i64 = 8;

fn floats(name: &str, dims: &[i64], data: Vec<f32>) -> TensorProto {
    TensorProto {
        name: name.to_string(),
        dims: dims.to_vec(),
        data_type: FLOAT,
        float_data: data,
        ..Default::default()
    }
}

fn node(op: &str, inputs: &[&str], output: &str, attribute: Vec<AttributeProto>) -> NodeProto {
    NodeProto {
        op_type: op.to_string(),
        name: output.to_string(),
        input: inputs.iter().map(|s| s.to_string()).collect(),
        output: vec![output.to_string()],
        attribute,
        ..Default::default()
    }
}

fn ints(name: &str, values: &[i64]) -> AttributeProto {
    AttributeProto {
        name: name.to_string(),
        r#type: 7,
        ints: values.to_vec(),
        ..Default::default()
    }
}

fn int(name: &str, value: i64) -> AttributeProto {
    AttributeProto {
        name: name.to_string(),
        r#type: 2,
        i: value,
        ..Default::default()
    }
}

/// A float tensor's declaration; `None` dimensions are named, free sizes.
fn value(name: &str, dims: &[Option<i64>]) -> ValueInfoProto {
    use tensor_shape_proto::dimension::Value;
    let dim = dims
        .iter()
        .enumerate()
        .map(|(k, d)| tensor_shape_proto::Dimension {
            value: Some(match d {
                Some(n) => Value::DimValue(*n),
                None => Value::DimParam(format!("d{k}")),
            }),
            ..Default::default()
        })
        .collect();
    ValueInfoProto {
        name: name.to_string(),
        r#type: Some(TypeProto {
            value: Some(type_proto::Value::TensorType(type_proto::Tensor {
                elem_type: FLOAT,
                shape: Some(TensorShapeProto { dim }),
            })),
            ..Default::default()
        }),
        ..Default::default()
    }
}

fn write_model(path: &Path, graph: GraphProto) {
    let model = ModelProto {
        ir_version: 7,
        opset_import: vec![OperatorSetIdProto {
            domain: String::new(),
            version: 13,
        }],
        producer_name: "swarmtopo tests".to_string(),
        graph: Some(graph),
        ..Default::default()
    };
    std::fs::write(path, model.encode_to_vec()).unwrap();
}

/// The grid detector: input `[1, 3, 64, 64]`, one box per 8×8 cell, centred on the cell,
/// 8×8 in size, with objectness sigmoid(40 (mean brightness − 0.5)) and one class of score 1.
/// The output is rows `[1, 64, 6]`.
fn grid_model(input: &[Option<i64>], output_rows: bool) -> GraphProto {
    let cells = (SIDE / CELL) as usize;
    let boxes = (cells * cells) as i64;
    let column = |f: &dyn Fn(usize, usize) -> f32| -> Vec<f32> {
        (0..cells * cells)
            .map(|k| f(k / cells, k % cells))
            .collect()
    };
    let half = CELL as f32 / 2.0;
    let weights = vec![1.0 / (3 * CELL * CELL) as f32; (3 * CELL * CELL) as usize];
    let initializer = vec![
        floats("w", &[1, 3, CELL, CELL], weights),
        floats("half", &[1], vec![0.5]),
        floats("gain", &[1], vec![40.0]),
        floats(
            "cx",
            &[1, boxes, 1],
            column(&|_, j| j as f32 * CELL as f32 + half),
        ),
        floats(
            "cy",
            &[1, boxes, 1],
            column(&|i, _| i as f32 * CELL as f32 + half),
        ),
        floats("size", &[1, boxes, 1], vec![CELL as f32; cells * cells]),
        floats("class", &[1, boxes, 1], vec![1.0; cells * cells]),
        TensorProto {
            name: "rows".to_string(),
            dims: vec![3],
            data_type: INT64,
            int64_data: vec![1, boxes, 1],
            ..Default::default()
        },
    ];
    let mut nodes = vec![
        node(
            "Conv",
            &["images", "w"],
            "mean",
            vec![
                ints("kernel_shape", &[CELL, CELL]),
                ints("strides", &[CELL, CELL]),
            ],
        ),
        node("Sub", &["mean", "half"], "centred", vec![]),
        node("Mul", &["centred", "gain"], "logit", vec![]),
        node("Sigmoid", &["logit"], "obj_grid", vec![]),
        node("Reshape", &["obj_grid", "rows"], "obj", vec![]),
        node(
            "Concat",
            &["cx", "cy", "size", "size", "obj", "class"],
            "output",
            vec![int("axis", 2)],
        ),
    ];
    let output = if output_rows {
        value("output", &[Some(1), Some(boxes), Some(6)])
    } else {
        nodes.truncate(4);
        value("obj_grid", &[Some(1), Some(1), Some(8), Some(8)])
    };
    GraphProto {
        name: "grid".to_string(),
        node: nodes,
        initializer,
        input: vec![value("images", input)],
        output: vec![output],
        ..Default::default()
    }
}

const FIXED: [Option<i64>; 4] = [Some(1), Some(3), Some(SIDE), Some(SIDE)];

#[test]
fn a_grid_model_finds_bright_squares_through_the_letterbox() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("grid.onnx");
    write_model(&path, grid_model(&FIXED, true));
    let model = OnnxModel::load(&path).unwrap();
    assert_eq!(model.input_size(), (64, 64));
    // A 128×96 frame goes into the 64×64 input at half size with 8 model pixels of padding
    // above and below: a 16×16 square on a 16-pixel grid, offset by 16 rows, is one cell.
    let mut frame = GrayImage::from_pixel(128, 96, image::Luma([25]));
    for (u0, v0) in [(16u32, 16u32), (80, 48)] {
        for v in v0..v0 + 16 {
            for u in u0..u0 + 16 {
                frame.put_pixel(u, v, image::Luma([230]));
            }
        }
    }
    let kind = DetectorKind::Model(Arc::new(model));
    assert!(kind.background_indices(100, &Params::default()).is_empty());
    assert!(kind.describe().contains("grid.onnx"), "{}", kind.describe());
    let mut detector = kind.detector::<GrayImage>(&[], &Params::default()).unwrap();
    let mut found = detector.detect(&frame).unwrap();
    found.sort_by(|a, b| a.u.total_cmp(&b.u));
    assert_eq!(found.len(), 2, "{found:?}");
    // Centres in the detector's convention: pixel centres at whole numbers.
    for (d, (u, v)) in found.iter().zip([(23.5, 23.5), (87.5, 55.5)]) {
        assert!((d.u - u).abs() < 1e-3 && (d.v - v).abs() < 1e-3, "{d:?}");
        assert_eq!(d.area, 256, "{d:?}");
        assert_eq!(d.bbox[2] - d.bbox[0], 15, "{d:?}");
        assert!(d.contrast > 0.9, "{d:?}");
    }
    // An empty frame: nothing.
    let empty = GrayImage::from_pixel(128, 96, image::Luma([25]));
    assert!(detector.detect(&empty).unwrap().is_empty());
    // A frame of the input's size goes in as it is; a smaller one only padded (16 rows above).
    for ((w, h), (u0, v0), want) in [
        ((64, 64), (16, 24), (19.5, 27.5)),
        ((64, 32), (8, 0), (11.5, 3.5)),
    ] {
        let mut frame = GrayImage::from_pixel(w, h, image::Luma([25]));
        for v in v0..v0 + 8 {
            for u in u0..u0 + 8 {
                frame.put_pixel(u, v, image::Luma([230]));
            }
        }
        let found = detector.detect(&frame).unwrap();
        assert_eq!(found.len(), 1, "{w}×{h}: {found:?}");
        assert!(
            (found[0].u - want.0).abs() < 1e-3 && (found[0].v - want.1).abs() < 1e-3,
            "{w}×{h}: {found:?}"
        );
    }
}

#[test]
fn models_that_cannot_serve_are_refused_with_the_reason() {
    let dir = tempfile::tempdir().unwrap();
    let free = dir.path().join("free.onnx");
    write_model(&free, grid_model(&[Some(1), Some(3), None, None], true));
    let err = OnnxModel::load(&free).unwrap_err().to_string();
    assert!(
        err.contains("free.onnx") && err.contains("fixed size"),
        "{err}"
    );

    let grid = dir.path().join("heatmap.onnx");
    write_model(&grid, grid_model(&FIXED, false));
    let err = OnnxModel::load(&grid).unwrap_err().to_string();
    assert!(
        err.contains("[1, 1, 8, 8]") && err.contains("YOLOv8"),
        "{err}"
    );

    let junk = dir.path().join("junk.onnx");
    std::fs::write(&junk, b"this is not a model").unwrap();
    let err = OnnxModel::load(&junk).unwrap_err().to_string();
    assert!(
        err.contains("junk.onnx") && err.contains("not an ONNX model"),
        "{err}"
    );

    let missing = dir.path().join("missing.onnx");
    assert!(OnnxModel::load(&missing).is_err());
}
