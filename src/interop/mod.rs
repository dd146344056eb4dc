//! Interoperability with the reference implementation (NeuralOC, the authors' PyTorch code):
//! its weights in safetensors form, keyed and laid out as PyTorch stores them
//! (`../shared/reference/README.md`).
//!
//! | key | shape | here |
//! | --- | --- | --- |
//! | `A` | `[r, d+1]` | `a` = Aᵀ `[d+1, r]` |
//! | `c.weight`, `c.bias` | `[1, d+1]`, `[1]` | `b` `[1, d+1]`, `c` `[1, 1]` |
//! | `w.weight` | `[1, m]` | `w` `[1, m]` |
//! | `N.layers.i.weight`, `.bias` | `[out, in]`, `[out]` | `k[i]` = transpose `[in, out]`, `k_bias[i]` `[1, out]` |

mod reference;
mod safetensors_file;

pub use reference::{ReferenceModel, ReferenceTensor};
pub use safetensors_file::{read_safetensors, write_safetensors};
mod import;

pub use import::{
    ImportOptions, export_run, import_run, import_run_config, imported_config, imported_config_for,
    problem_from_file, reference_name, settings_note,
};
mod pth_file;

pub use pth_file::{SETTING_KEYS, UNUSED_KEYS, read_pth, read_pth_settings, settings_from_pickle};
