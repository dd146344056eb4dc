//! Choosing the compute device by name (`--device ndarray|flex|wgpu|cuda`).
//!
//! Each backend is a cargo feature; a name whose feature was not compiled in is an error that
//! says how to enable it. A GPU device that is compiled in is probed before it is handed out:
//! without an adapter (no GPU, no Vulkan driver, no NVIDIA driver) the error names the device
//! and what is missing, instead of a panic at the first tensor operation deep inside wgpu or
//! CUDA. The rest of the crate only sees `burn::tensor::Device`.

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
///
/// # Errors
/// [`Error::UnknownDevice`] for a name not in [`DEVICE_NAMES`], [`Error::DeviceUnavailable`]
/// for one not compiled in, [`Error::NoAdapter`] for a GPU device this machine cannot run.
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
                return wgpu_device();
            }
            Err(unavailable())
        }
        "cuda" => {
            #[cfg(feature = "cuda")]
            {
                return cuda_device();
            }
            Err(unavailable())
        }
        other => Err(Error::UnknownDevice {
            name: other.to_string(),
            allowed: DEVICE_NAMES.join(", "),
        }),
    }
}

/// The wgpu device on wgpu's default adapter (a GPU if there is one; Mesa's lavapipe on a
/// machine with only its software Vulkan driver), initialised once per process: burn's
/// runtime may be initialised only once, and `Device::wgpu` would defer the adapter request
/// to the first tensor operation, which panics when there is none.
#[cfg(feature = "wgpu")]
fn wgpu_device() -> Result<Device> {
    use std::sync::OnceLock;
    static DEVICE: OnceLock<std::result::Result<Device, String>> = OnceLock::new();
    DEVICE
        .get_or_init(|| Device::wgpu_options().init().map_err(|e| e.to_string()))
        .clone()
        .map_err(|detail| Error::NoAdapter {
            name: "wgpu".into(),
            missing: "no GPU adapter or Vulkan driver was found (without a GPU, Mesa's software \
                      driver serves: `apt-get install mesa-vulkan-drivers libvulkan1`)"
                .into(),
            detail,
        })
}

/// CUDA device 0, once the driver lists at least one device (burn's enumeration asks whether
/// `libcuda` is present before loading it, so this does not panic on a machine without it).
#[cfg(feature = "cuda")]
fn cuda_device() -> Result<Device> {
    use burn::tensor::DeviceType;
    let found = Device::enumerate(DeviceType::Cuda).len();
    if found == 0 {
        return Err(Error::NoAdapter {
            name: "cuda".into(),
            missing: "no NVIDIA GPU was found".into(),
            detail: "the CUDA driver (libcuda.so) is absent or lists no device".into(),
        });
    }
    Ok(Device::cuda(0))
}
