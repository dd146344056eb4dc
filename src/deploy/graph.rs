//! A small builder of ONNX graphs: values are `[n, k]` blocks named in order of creation,
//! constants become initializers, and every node is one standard operator of the default
//! domain.

use super::proto::{
    AttributeProto, Dimension, DimensionValue, FLOAT, GraphProto, INT64, NodeProto, TensorProto,
    TensorShapeProto, TypeProto, ValueInfoProto, attribute_type, type_proto,
};
use crate::problem::dynamics::{GraphOps, Node};

/// The symbolic batch dimension of every input and output.
pub const BATCH: &str = "n";

/// An attribute of a node.
#[derive(Debug, Clone, Copy)]
pub enum Attr {
    Int(&'static str, i64),
    Float(&'static str, f32),
}

/// The graph being built.
#[derive(Debug, Default)]
pub struct Graph {
    names: Vec<String>,
    nodes: Vec<NodeProto>,
    initializers: Vec<TensorProto>,
    inputs: Vec<ValueInfoProto>,
    outputs: Vec<ValueInfoProto>,
}

/// The value info of a float tensor `[n, width]`.
fn batch_info(name: &str, width: usize, doc: &str) -> ValueInfoProto {
    let dim = |value| Dimension { value: Some(value) };
    ValueInfoProto {
        name: name.to_string(),
        r#type: Some(TypeProto {
            value: Some(type_proto::Value::TensorType(type_proto::Tensor {
                elem_type: FLOAT,
                shape: Some(TensorShapeProto {
                    dim: vec![
                        dim(DimensionValue::DimParam(BATCH.to_string())),
                        dim(DimensionValue::DimValue(width as i64)),
                    ],
                }),
            })),
        }),
        doc_string: doc.to_string(),
    }
}

impl Graph {
    fn fresh(&mut self, name: String) -> Node {
        self.names.push(name);
        Node(self.names.len() - 1)
    }

    fn name(&self, v: Node) -> &str {
        &self.names[v.0]
    }

    /// A graph input `[n, width]`.
    pub fn input(&mut self, name: &str, width: usize, doc: &str) -> Node {
        self.inputs.push(batch_info(name, width, doc));
        self.fresh(name.to_string())
    }

    /// Makes `v` the graph output `name`, `[n, width]`.
    pub fn output(&mut self, v: Node, name: &str, width: usize, doc: &str) {
        let node = NodeProto {
            input: vec![self.name(v).to_string()],
            output: vec![name.to_string()],
            name: name.to_string(),
            op_type: "Identity".into(),
            attribute: Vec::new(),
        };
        self.nodes.push(node);
        self.outputs.push(batch_info(name, width, doc));
    }

    /// A float initializer of shape `dims` (row-major `values`), named after `hint`.
    pub fn weight(&mut self, hint: &str, dims: &[usize], values: &[f32]) -> Node {
        debug_assert_eq!(dims.iter().product::<usize>(), values.len());
        let name = format!("{hint}_{}", self.names.len());
        self.initializers.push(TensorProto {
            dims: dims.iter().map(|&d| d as i64).collect(),
            data_type: FLOAT,
            name: name.clone(),
            raw_data: values.iter().flat_map(|v| v.to_le_bytes()).collect(),
        });
        self.fresh(name)
    }

    /// An int64 initializer `[len]`.
    fn indices(&mut self, hint: &str, values: &[i64]) -> Node {
        let name = format!("{hint}_{}", self.names.len());
        self.initializers.push(TensorProto {
            dims: vec![values.len() as i64],
            data_type: INT64,
            name: name.clone(),
            raw_data: values.iter().flat_map(|v| v.to_le_bytes()).collect(),
        });
        self.fresh(name)
    }

    /// One node of `op` on `inputs`, returning its single output.
    pub fn op(&mut self, op: &str, inputs: &[Node], attrs: &[Attr]) -> Node {
        let out = format!("{}_{}", op.to_lowercase(), self.names.len());
        let attribute = attrs
            .iter()
            .map(|a| match *a {
                Attr::Int(name, i) => AttributeProto {
                    name: name.into(),
                    r#type: attribute_type::INT,
                    i,
                    ..Default::default()
                },
                Attr::Float(name, f) => AttributeProto {
                    name: name.into(),
                    r#type: attribute_type::FLOAT,
                    f,
                    ..Default::default()
                },
            })
            .collect();
        self.nodes.push(NodeProto {
            input: inputs.iter().map(|&v| self.name(v).to_string()).collect(),
            output: vec![out.clone()],
            name: out.clone(),
            op_type: op.into(),
            attribute,
        });
        self.fresh(out)
    }

    /// Y = α A Bᵀ + C (ONNX `Gemm` with `transB = 1`, β = 1): `a` `[n, k]`, `b` `[j, k]`,
    /// `c` broadcast to `[n, j]`.
    pub fn gemm_bt(&mut self, a: Node, b: Node, c: Node, alpha: f32) -> Node {
        self.op(
            "Gemm",
            &[a, b, c],
            &[Attr::Int("transB", 1), Attr::Float("alpha", alpha)],
        )
    }

    /// The columns `start .. start + len` of `v`.
    pub fn slice_columns(&mut self, v: Node, start: usize, len: usize) -> Node {
        let starts = self.indices("start", &[start as i64]);
        let ends = self.indices("end", &[(start + len) as i64]);
        let axes = self.indices("axis", &[1]);
        self.op("Slice", &[v, starts, ends, axes], &[])
    }

    /// The graph message.
    pub fn finish(self, name: &str, doc: &str) -> GraphProto {
        GraphProto {
            node: self.nodes,
            name: name.to_string(),
            initializer: self.initializers,
            doc_string: doc.to_string(),
            input: self.inputs,
            output: self.outputs,
        }
    }
}

impl GraphOps for Graph {
    fn columns(&mut self, v: Node, indices: &[usize]) -> Node {
        let idx: Vec<i64> = indices.iter().map(|&i| i as i64).collect();
        let idx = self.indices("columns", &idx);
        self.op("Gather", &[v, idx], &[Attr::Int("axis", 1)])
    }
    fn constant(&mut self, row: &[f32]) -> Node {
        self.weight("const", &[1, row.len()], row)
    }
    fn concat(&mut self, parts: &[Node]) -> Node {
        self.op("Concat", parts, &[Attr::Int("axis", 1)])
    }
    fn add(&mut self, a: Node, b: Node) -> Node {
        self.op("Add", &[a, b], &[])
    }
    fn sub(&mut self, a: Node, b: Node) -> Node {
        self.op("Sub", &[a, b], &[])
    }
    fn mul(&mut self, a: Node, b: Node) -> Node {
        self.op("Mul", &[a, b], &[])
    }
    fn div(&mut self, a: Node, b: Node) -> Node {
        self.op("Div", &[a, b], &[])
    }
    fn neg(&mut self, a: Node) -> Node {
        self.op("Neg", &[a], &[])
    }
    fn sin(&mut self, a: Node) -> Node {
        self.op("Sin", &[a], &[])
    }
    fn cos(&mut self, a: Node) -> Node {
        self.op("Cos", &[a], &[])
    }
}
