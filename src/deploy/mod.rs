//! Deploying the feedback law (paper Sec. III: the value function gives the control in closed
//! form): u(t, x) = u*(t, x, ∇ₓΦ(x, t)) exported as an ONNX model of standard operators, so
//! that onnxruntime, TensorRT, OpenVINO or tract evaluate it to the
//! [`crate::controller::Controller`]'s numbers outside this binary.

mod graph;
mod onnx;
pub mod proto;

pub use onnx::{OPSET, OnnxExport, OnnxOutput, export_onnx, onnx_model, parse_outputs};
