//! Choosing the compute device by name (`--device ndarray|flex|wgpu|cuda`).
//!
//! Each backend is a cargo feature; a name whose feature was not compiled in is an error that
//! says how to enable it. A GPU device that is compiled in is probed before it is handed out:
//! without an adapter (no GPU, no Vulkan driver, no NVIDIA driver) the error names the device
//! and what is missing, instead of a panic at the first tensor operation deep inside wgpu or
//! CUDA. The rest of the crate only sees `burn::tensor::Device`.
//!
//! In a job of several processes per node (`mpirun`, `srun`), each process takes the GPU of its
//! local rank ([`local_rank`], [`device_for_local_rank`]): one rank per GPU.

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

/// Variables that say a process's index among the processes of a job on its node, in the
/// order they are read: Open MPI's, MPICH's (hydra), MVAPICH's, and Slurm's (`srun`).
pub const LOCAL_RANK_VARIABLES: [&str; 4] = [
    "OMPI_COMM_WORLD_LOCAL_RANK",
    "MPI_LOCALRANKID",
    "MV2_COMM_WORLD_LOCAL_RANK",
    "SLURM_LOCALID",
];

/// This process's index among its job's processes on this node, from the first of
/// [`LOCAL_RANK_VARIABLES`] that `lookup` finds (`None` when none is set).
///
/// # Errors
/// [`Error::Invalid`] when the first one set is not a non-negative integer.
pub fn local_rank(lookup: impl Fn(&str) -> Option<String>) -> Result<Option<usize>> {
    for name in LOCAL_RANK_VARIABLES {
        if let Some(value) = lookup(name) {
            return value.trim().parse().map(Some).map_err(|_| {
                Error::Invalid(format!(
                    "{name}={value:?} is not a local rank (a non-negative integer)"
                ))
            });
        }
    }
    Ok(None)
}

/// [`device_by_name`] for the process of local rank `local_rank` on its node: a GPU device
/// takes the GPU of index `local_rank` (modulo the GPUs this process sees: under
/// `CUDA_VISIBLE_DEVICES` or Slurm's `--gpus-per-task=1` each rank sees one, its own); the
/// CPU devices are the same for every rank.
pub fn device_for_local_rank(name: &str, local_rank: usize) -> Result<Device> {
    match name {
        #[cfg(feature = "wgpu")]
        "wgpu" => wgpu_device_at(local_rank),
        #[cfg(feature = "cuda")]
        "cuda" => cuda_device_at(local_rank),
        _ => {
            let _ = local_rank;
            device_by_name(name)
        }
    }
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

/// The wgpu device on the discrete GPU of index `index` (modulo the discrete GPUs found; the
/// default adapter where there are none).
#[cfg(feature = "wgpu")]
fn wgpu_device_at(index: usize) -> Result<Device> {
    use burn::tensor::{DeviceKind, DeviceType};
    let gpus = Device::enumerate(DeviceType::Wgpu).len();
    if gpus <= 1 {
        return wgpu_device();
    }
    Device::wgpu_options()
        .device_kind(DeviceKind::DiscreteGpu(index % gpus))
        .init()
        .map_err(|e| Error::NoAdapter {
            name: "wgpu".into(),
            missing: format!("the GPU of index {} could not be opened", index % gpus),
            detail: e.to_string(),
        })
}

/// CUDA device `index` modulo the devices the driver lists.
#[cfg(feature = "cuda")]
fn cuda_device_at(index: usize) -> Result<Device> {
    use burn::tensor::DeviceType;
    cuda_device()?;
    let found = Device::enumerate(DeviceType::Cuda).len();
    Ok(Device::cuda(index % found))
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

#[cfg(test)]
mod tests;
