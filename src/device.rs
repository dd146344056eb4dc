//! Choosing the compute device by name (`--device ndarray|flex|wgpu|cuda`).
//!
//! Each backend is a cargo feature; a name whose feature was not compiled in is an error that
//! says how to enable it. The rest of the crate only sees `burn::tensor::Device`.

use burn::tensor::Device;

use crate::error::{Error, Result};

/// The device names the CLI accepts, in the order they are listed in messages.
pub const DEVICE_NAMES: [&str; 4] = ["ndarray", "flex", "wgpu", "cuda"];

/// Device names compiled into this binary.
pub fn available_devices() -> Vec<&'static str> {
    let mut names = Vec::new();
    if cfg!(feature = "ndarray") {
        names.push("ndarray");
    }
    if cfg!(feature = "flex") {
        names.push("flex");
    }
    if cfg!(feature = "wgpu") {
        names.push("wgpu");
    }
    if cfg!(feature = "cuda") {
        names.push("cuda");
    }
    names
}

/// The default device name: ndarray when compiled in, else the first available.
pub fn default_device_name() -> &'static str {
    available_devices().first().copied().unwrap_or("ndarray")
}

/// The plain (non-autodiff) device called `name`.
#[allow(unreachable_code)]
pub fn device_by_name(name: &str) -> Result<Device> {
    let unavailable = || Error::DeviceUnavailable {
        name: name.to_string(),
        available: available_devices().join(", "),
    };
    match name {
        "ndarray" => {
            #[cfg(feature = "ndarray")]
            {
                #[allow(deprecated)]
                return Ok(Device::ndarray());
            }
            Err(unavailable())
        }
        "flex" => {
            #[cfg(feature = "flex")]
            {
                return Ok(Device::flex());
            }
            Err(unavailable())
        }
        "wgpu" => {
            #[cfg(feature = "wgpu")]
            {
                return Ok(Device::wgpu(Default::default()));
            }
            Err(unavailable())
        }
        "cuda" => {
            #[cfg(feature = "cuda")]
            {
                return Ok(Device::cuda(0));
            }
            Err(unavailable())
        }
        other => Err(Error::UnknownDevice {
            name: other.to_string(),
            allowed: DEVICE_NAMES.join(", "),
        }),
    }
}
