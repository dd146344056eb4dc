use std::collections::BTreeMap;

use prost::Message;

use super::*;
use crate::deploy::proto::{
    DimensionValue, FLOAT, GraphProto, ModelProto, ValueInfoProto, type_proto,
};
use crate::device::device_by_name;

fn corridor() -> (ValueFn, Box<dyn Problem>) {
    let device = device_by_name("ndarray").unwrap();
    let run = RunDir::open(Path::new("checkpoints/corridor")).unwrap();
    (run.best_model(&device).unwrap(), run.problem().unwrap())
}

fn decode(bytes: &[u8]) -> ModelProto {
    ModelProto::decode(bytes).expect("the export decodes as an ONNX ModelProto")
}

/// (name, [batch dim, width]) of a value info.
fn shape(info: &ValueInfoProto) -> (String, Vec<String>) {
    let Some(type_proto::Value::TensorType(t)) = info.r#type.as_ref().and_then(|t| t.value.clone())
    else {
        panic!("{} is not a tensor", info.name)
    };
    assert_eq!(t.elem_type, FLOAT, "{} is float32", info.name);
    let dims = t
        .shape
        .unwrap()
        .dim
        .into_iter()
        .map(|d| match d.value {
            Some(DimensionValue::DimParam(p)) => p,
            Some(DimensionValue::DimValue(v)) => v.to_string(),
            None => "?".into(),
        })
        .collect();
    (info.name.clone(), dims)
}

#[test]
fn export_parses_outputs_in_graph_order_and_names_the_allowed_ones() {
    use OnnxOutput::*;
    assert_eq!(parse_outputs("control").unwrap(), vec![Control]);
    assert_eq!(
        parse_outputs("gradient, value,control,value").unwrap(),
        vec![Control, Value, Gradient]
    );
    for bad in ["controls", "", "control,,value"] {
        let e = parse_outputs(bad).unwrap_err().to_string();
        assert!(
            e.contains("allowed: control, value, gradient"),
            "{bad:?}: {e}"
        );
    }
}

#[test]
fn export_writes_opset_17_named_dynamic_inputs_outputs_and_metadata() {
    let (value_fn, problem) = corridor();
    let model = decode(&onnx_model(&value_fn, problem.as_ref(), &OnnxOutput::ALL).unwrap());
    assert_eq!(model.ir_version, 8);
    assert_eq!(model.opset_import.len(), 1);
    assert_eq!(model.opset_import[0].version, 17);
    assert_eq!(model.opset_import[0].domain, "");
    let graph = model.graph.unwrap();
    let inputs: Vec<_> = graph.input.iter().map(shape).collect();
    let n = |w: &str| vec!["n".to_string(), w.to_string()];
    assert_eq!(inputs, vec![("t".into(), n("1")), ("x".into(), n("4"))]);
    let outputs: Vec<_> = graph.output.iter().map(shape).collect();
    assert_eq!(
        outputs,
        vec![
            ("control".into(), n("4")),
            ("value".into(), n("1")),
            ("gradient".into(), n("5"))
        ]
    );
    let meta: BTreeMap<_, _> = model
        .metadata_props
        .into_iter()
        .map(|e| (e.key, e.value))
        .collect();
    assert_eq!(meta["problem"], "corridor");
    assert_eq!(meta["state_dim"], "4");
    assert_eq!(meta["control_dim"], "4");
    assert_eq!(meta["neural_oc_version"], env!("CARGO_PKG_VERSION"));
    assert_eq!(meta["state_names"], "agent1.x,agent1.y,agent2.x,agent2.y");
    assert_eq!(
        meta["control_names"],
        "agent1.vx,agent1.vy,agent2.vx,agent2.vy"
    );
    // Only standard operators of the default domain.
    let standard = [
        "Abs", "Add", "Concat", "Exp", "Gemm", "Identity", "Log", "MatMul", "Mul", "Neg", "Slice",
        "Tanh",
    ];
    for node in &graph.node {
        assert!(
            standard.contains(&node.op_type.as_str()),
            "{}",
            node.op_type
        );
    }
}

#[test]
fn export_stores_each_weight_once() {
    let (value_fn, problem) = corridor();
    let model = decode(&onnx_model(&value_fn, problem.as_ref(), &OnnxOutput::ALL).unwrap());
    let floats: usize = model
        .graph
        .unwrap()
        .initializer
        .iter()
        .filter(|t| t.data_type == FLOAT)
        .map(|t| t.raw_data.len() / 4)
        .sum();
    // θ, c, and a handful of scalars (σ's −2 and 1, ½ per rank entry).
    let theta = value_fn.layout().len() + 1;
    assert!(
        floats >= theta && floats <= theta + 2 + value_fn.rank() + 4,
        "{floats} floats for θ of {theta}"
    );
}

#[test]
fn export_of_the_control_alone_has_one_output_and_no_value_branch() {
    let (value_fn, problem) = corridor();
    let graph = decode(&onnx_model(&value_fn, problem.as_ref(), &[OnnxOutput::Control]).unwrap())
        .graph
        .unwrap();
    assert_eq!(graph.output.len(), 1);
    assert_eq!(graph.output[0].name, "control");
    // σ of the last layer only feeds Φ: one σ (one Log) for n_th = 2.
    let count =
        |graph: &GraphProto, op: &str| graph.node.iter().filter(|n| n.op_type == op).count();
    assert_eq!(count(&graph, "Log"), value_fn.n_th - 1);
    assert!(onnx_model(&value_fn, problem.as_ref(), &[]).is_err());
    // And Φ alone needs no tanh.
    let value = decode(&onnx_model(&value_fn, problem.as_ref(), &[OnnxOutput::Value]).unwrap())
        .graph
        .unwrap();
    assert_eq!(count(&value, "Tanh"), 0);
    assert_eq!(count(&value, "Log"), value_fn.n_th);
    // Every initializer feeds a node (runtimes warn about unused ones).
    for graph in [&graph, &value] {
        for init in &graph.initializer {
            let used = graph.node.iter().any(|n| n.input.contains(&init.name));
            assert!(used, "unused initializer {}", init.name);
        }
    }
}

#[test]
fn export_rejects_a_missing_folder_and_writes_nothing() {
    let device = device_by_name("ndarray").unwrap();
    let run = RunDir::open(Path::new("checkpoints/corridor")).unwrap();
    let missing = std::env::temp_dir().join(format!("neural-oc-no-such-{}", std::process::id()));
    let path = missing.join("policy.onnx");
    let e = export_onnx(&run, &path, &[OnnxOutput::Control], &device)
        .unwrap_err()
        .to_string();
    assert!(e.contains(&missing.display().to_string()), "{e}");
    assert!(!missing.exists());
}

/// ẋ = −x + u: a system that states no lowering of Bᵀp.
#[derive(Debug, Clone)]
struct Unlowered {
    weights: Vec<f32>,
}

impl crate::problem::ControlAffine for Unlowered {
    fn state_dim(&self) -> usize {
        self.weights.len()
    }
    fn control_dim(&self) -> usize {
        self.weights.len()
    }
    fn clone_box(&self) -> Box<dyn crate::problem::ControlAffine> {
        Box::new(self.clone())
    }
    fn control_weights(&self) -> &[f32] {
        &self.weights
    }
    fn drift(&self, _t: f32, x: burn::tensor::Tensor<2>) -> Option<burn::tensor::Tensor<2>> {
        Some(-x)
    }
    fn input(
        &self,
        _t: f32,
        _x: burn::tensor::Tensor<2>,
        u: burn::tensor::Tensor<2>,
    ) -> burn::tensor::Tensor<2> {
        u
    }
    fn input_transpose(
        &self,
        _t: f32,
        _x: burn::tensor::Tensor<2>,
        p: burn::tensor::Tensor<2>,
    ) -> burn::tensor::Tensor<2> {
        p
    }
    fn drift_host(&self, _t: f32, x: &[f32], out: &mut [f32]) {
        out.iter_mut().zip(x).for_each(|(o, v)| *o = -v);
    }
    fn add_input_host(&self, _t: f32, _x: &[f32], u: &[f32], out: &mut [f32]) {
        out.iter_mut().zip(u).for_each(|(o, v)| *o += v);
    }
    fn input_transpose_host(&self, _t: f32, _x: &[f32], p: &[f32], out: &mut [f32]) {
        out.copy_from_slice(p);
    }
}

#[derive(Debug)]
struct UnloweredProblem {
    system: Unlowered,
    x0: Vec<f32>,
}

impl Problem for UnloweredProblem {
    fn name(&self) -> &str {
        "unlowered"
    }
    fn system(&self) -> &dyn crate::problem::ControlAffine {
        &self.system
    }
    fn initial_state(&self) -> &[f32] {
        &self.x0
    }
    fn target(&self) -> &[f32] {
        &self.x0
    }
    fn initial_std(&self) -> f32 {
        1.0
    }
    fn multipliers(&self) -> crate::problem::Multipliers {
        crate::problem::Multipliers::from_array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    }
    fn set_multipliers(&mut self, _: crate::problem::Multipliers) {}
}

#[test]
fn export_of_a_system_without_an_onnx_form_names_it_and_still_gives_phi() {
    let (value_fn, _) = corridor();
    let problem = UnloweredProblem {
        system: Unlowered {
            weights: vec![1.0; 4],
        },
        x0: vec![0.0; 4],
    };
    let e = onnx_model(&value_fn, &problem, &[OnnxOutput::Control])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("`unlowered`") && e.contains("no ONNX form"),
        "{e}"
    );
    let both = [OnnxOutput::Value, OnnxOutput::Gradient];
    let model = decode(&onnx_model(&value_fn, &problem, &both).unwrap());
    let meta: Vec<_> = model
        .metadata_props
        .iter()
        .map(|e| e.key.as_str())
        .collect();
    assert!(
        !meta.contains(&"state_names"),
        "no names are known: {meta:?}"
    );
}
