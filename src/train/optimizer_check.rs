//! Checking that a saved Adam state belongs to the model it is loaded for.
//!
//! burn keys the optimizer state by parameter id and silently starts afresh for a parameter
//! whose id it does not find, so a missing, truncated or foreign `optimizer.bpk` would resume
//! with a fresh Adam and no longer continue the run exactly. This reads the record's tensors
//! (names, shapes, parameter ids) without loading them and compares them with the model's.

use std::collections::BTreeMap;

use burn::module::{Module, ModuleVisitor, Param};
use burn::store::burn_pack::Reader;
use burn::tensor::{Bytes, Tensor};

use crate::value_fn::ValueFn;

/// The parameters of `model`: id and shape.
fn parameters(model: &ValueFn) -> BTreeMap<u64, Vec<usize>> {
    struct Collect(BTreeMap<u64, Vec<usize>>);
    impl ModuleVisitor for Collect {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            self.0.insert(param.id.val(), param.val().dims().to_vec());
        }
    }
    let mut collect = Collect(BTreeMap::new());
    model.visit(&mut collect);
    collect.0
}

/// Checks that the optimizer record `bytes` holds state for every parameter of `model`, each
/// with the parameter's shape, and for nothing else. A run at iteration 0 (an import) may have
/// an empty record.
pub fn check(bytes: Bytes, model: &ValueFn, iteration: usize) -> Result<(), String> {
    let tensors = Reader::from_bytes(bytes)
        .and_then(Reader::into_tensors)
        .map_err(|e| format!("unreadable Adam state ({e})"))?;
    let mut state: BTreeMap<u64, Vec<Vec<usize>>> = BTreeMap::new();
    for t in &tensors {
        let id = t
            .param_id
            .ok_or_else(|| format!("Adam state tensor `{}` names no parameter", t.name))?;
        state.entry(id).or_default().push(t.shape.to_vec());
    }
    if state.is_empty() && iteration == 0 {
        return Ok(());
    }
    let params = parameters(model);
    for (id, shape) in &params {
        match state.get(id) {
            None => {
                return Err(format!(
                    "the Adam state has no entry for a parameter of shape {shape:?} \
                     (it is incomplete or from another model)"
                ));
            }
            Some(shapes) if shapes.iter().any(|s| s != shape) => {
                return Err(format!(
                    "the Adam state of a parameter of shape {shape:?} has shapes {shapes:?} \
                     (it is from another model)"
                ));
            }
            Some(_) => {}
        }
    }
    if let Some(extra) = state.keys().find(|id| !params.contains_key(id)) {
        return Err(format!(
            "the Adam state holds parameter {extra}, which the model does not have \
             (it is from another model)"
        ));
    }
    Ok(())
}
