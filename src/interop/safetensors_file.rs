//! Reading and writing the reference's weights as safetensors files.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use safetensors::SafeTensors;
use safetensors::tensor::{Dtype, TensorView};

use super::{ReferenceModel, ReferenceTensor};
use crate::error::{Error, Result};
use crate::train::checkpoint::write_atomic;

/// Reads a safetensors file of float32 tensors and its `__metadata__`.
pub fn read_safetensors(path: &Path) -> Result<ReferenceModel> {
    let bytes = crate::input::read_capped(path, "weights", crate::input::MAX_WEIGHT_BYTES)?;
    let source = path.display().to_string();
    let not_st = |e: safetensors::SafeTensorError| {
        Error::Invalid(format!("{source}: not a safetensors file ({e})"))
    };
    let (_, metadata) = SafeTensors::read_metadata(&bytes).map_err(not_st)?;
    let file = SafeTensors::deserialize(&bytes).map_err(not_st)?;
    let mut tensors = BTreeMap::new();
    for (key, view) in file.tensors() {
        if view.dtype() != Dtype::F32 {
            return Err(Error::Invalid(format!(
                "{source}: key `{key}` is {:?}, expected F32",
                view.dtype()
            )));
        }
        let values = view
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        tensors.insert(
            key,
            ReferenceTensor {
                shape: view.shape().to_vec(),
                values,
            },
        );
    }
    let settings = metadata
        .metadata()
        .clone()
        .unwrap_or_default()
        .into_iter()
        .collect();
    Ok(ReferenceModel {
        source,
        tensors,
        settings,
        unused: BTreeMap::new(),
    })
}

/// Writes `tensors` (float32) with `settings` as `__metadata__` to `path`, atomically.
pub fn write_safetensors(
    path: &Path,
    tensors: &BTreeMap<String, ReferenceTensor>,
    settings: &BTreeMap<String, String>,
) -> Result<()> {
    let raw: Vec<(String, Vec<usize>, Vec<u8>)> = tensors
        .iter()
        .map(|(k, t)| {
            let bytes = t.values.iter().flat_map(|v| v.to_le_bytes()).collect();
            (k.clone(), t.shape.clone(), bytes)
        })
        .collect();
    let views = raw
        .iter()
        .map(|(k, shape, bytes)| {
            TensorView::new(Dtype::F32, shape.clone(), bytes)
                .map(|v| (k.clone(), v))
                .map_err(|e| Error::Invalid(format!("{}: key `{k}`: {e}", path.display())))
        })
        .collect::<Result<Vec<_>>>()?;
    let meta: HashMap<String, String> = settings.clone().into_iter().collect();
    let bytes = safetensors::serialize(views, Some(meta))
        .map_err(|e| Error::Invalid(format!("{}: {e}", path.display())))?;
    write_atomic(path, &bytes)
}
