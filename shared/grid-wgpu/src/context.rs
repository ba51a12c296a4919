//! Adapter selection and the device, with its errors captured instead of panicking.

use dmloc_grid::GridError;
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// The longest a wait for the device may take before it counts as hung. Generous: a
/// software adapter needs about a second for one motion step at the paper's size.
const WAIT_TIMEOUT: Duration = Duration::from_secs(120);

/// Which adapters [`GpuContext::open`] accepts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Preference {
    /// Only a real GPU (discrete or integrated); otherwise none, and the caller uses the
    /// CPU backend, which is faster than any software adapter.
    Auto,
    /// Any adapter, software ones (lavapipe) included; none is an error.
    Wgpu,
}

/// Why no device could be opened.
#[derive(Debug, thiserror::Error)]
pub enum WgpuError {
    /// No adapter that [`Preference::Wgpu`] accepts and that runs compute shaders.
    #[error(
        "no wgpu adapter found: install a Vulkan driver (mesa-vulkan-drivers for software \
         rendering) or use backend = \"cpu\""
    )]
    NoAdapter,
    /// The chosen adapter would not open a device (under [`Preference::Auto`] this falls
    /// back to the CPU backend instead).
    #[error("wgpu adapter {adapter}: cannot open a device: {message}")]
    RequestDevice {
        /// The adapter's name.
        adapter: String,
        /// wgpu's reason.
        message: String,
    },
}

impl From<WgpuError> for GridError {
    fn from(e: WgpuError) -> Self {
        GridError::Backend {
            backend: "wgpu",
            message: e.to_string(),
        }
    }
}

/// The first asynchronous device error (validation, out of memory, device lost). wgpu
/// reports these through callbacks, whose default is to panic; here they are kept and
/// every later call of the backend returns them.
pub(crate) type ErrorSlot = Arc<Mutex<Option<String>>>;

fn record(slot: &ErrorSlot, message: String) {
    let mut s = slot.lock().unwrap_or_else(|p| p.into_inner());
    if s.is_none() {
        *s = Some(message);
    }
}

/// An opened device and queue on the chosen adapter. Cheap to clone (shared handles).
#[derive(Clone)]
pub struct GpuContext {
    pub(crate) device: wgpu::Device,
    pub(crate) queue: wgpu::Queue,
    info: wgpu::AdapterInfo,
    pub(crate) errors: ErrorSlot,
}

impl std::fmt::Debug for GpuContext {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuContext")
            .field("adapter", &self.info.name)
            .field("device_type", &self.info.device_type)
            .field("backend", &self.info.backend)
            .finish()
    }
}

/// Lower is better; None: unusable for this preference.
fn rank(t: wgpu::DeviceType, pref: Preference) -> Option<u8> {
    use wgpu::DeviceType::*;
    match (t, pref) {
        (DiscreteGpu, _) => Some(0),
        (IntegratedGpu, _) => Some(1),
        (_, Preference::Auto) => None,
        (VirtualGpu, Preference::Wgpu) => Some(2),
        (Cpu, Preference::Wgpu) => Some(3),
        (Other, Preference::Wgpu) => Some(4),
    }
}

/// A short English name of a device type, for logs and reports.
pub fn device_type_name(t: wgpu::DeviceType) -> &'static str {
    match t {
        wgpu::DeviceType::DiscreteGpu => "discrete GPU",
        wgpu::DeviceType::IntegratedGpu => "integrated GPU",
        wgpu::DeviceType::VirtualGpu => "virtual GPU",
        wgpu::DeviceType::Cpu => "software (CPU)",
        wgpu::DeviceType::Other => "other",
    }
}

impl GpuContext {
    /// Opens the best adapter `pref` allows. `Ok(None)` only for [`Preference::Auto`]
    /// without a real GPU (or when a real GPU's device cannot be opened, logged as a
    /// warning): the caller falls back to the CPU backend.
    pub fn open(pref: Preference) -> Result<Option<Self>, WgpuError> {
        // WGPU_BACKEND and friends may narrow the search.
        let instance =
            wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
        let adapters = pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()));
        let compute = |a: &wgpu::Adapter| {
            a.get_downlevel_capabilities()
                .flags
                .contains(wgpu::DownlevelFlags::COMPUTE_SHADERS)
        };
        let found: Vec<String> = adapters
            .iter()
            .map(|a| {
                let i = a.get_info();
                format!("{} ({})", i.name, device_type_name(i.device_type))
            })
            .collect();
        let best = adapters
            .into_iter()
            .filter(compute)
            .filter_map(|a| rank(a.get_info().device_type, pref).map(|r| (r, a)))
            .min_by_key(|(r, _)| *r)
            .map(|(_, a)| a);
        let Some(adapter) = best else {
            return match pref {
                Preference::Wgpu => Err(WgpuError::NoAdapter),
                Preference::Auto => {
                    tracing::debug!(
                        adapters = ?found,
                        "backend auto: no real GPU adapter, using the CPU backend"
                    );
                    Ok(None)
                }
            };
        };
        let info = adapter.get_info();
        let desc = wgpu::DeviceDescriptor {
            label: Some("dmloc-grid"),
            // The adapter's own limits: a big belief volume needs its largest storage buffer.
            required_limits: adapter.limits(),
            ..Default::default()
        };
        let (device, queue) = match pollster::block_on(adapter.request_device(&desc)) {
            Ok(dq) => dq,
            Err(e) => {
                let err = WgpuError::RequestDevice {
                    adapter: info.name.clone(),
                    message: e.to_string(),
                };
                if pref == Preference::Auto {
                    tracing::warn!("backend auto: {err}; using the CPU backend");
                    return Ok(None);
                }
                return Err(err);
            }
        };
        let errors: ErrorSlot = Arc::default();
        let slot = errors.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            tracing::error!("wgpu device error: {e}");
            record(&slot, format!("device error: {e}"));
        }));
        let slot = errors.clone();
        device.set_device_lost_callback(move |reason, message| {
            record(&slot, format!("device lost ({reason:?}): {message}"));
        });
        tracing::info!(
            adapter = %info.name,
            device_type = device_type_name(info.device_type),
            backend = ?info.backend,
            driver = %info.driver,
            "wgpu adapter selected"
        );
        Ok(Some(Self {
            device,
            queue,
            info,
            errors,
        }))
    }

    /// Everything wgpu reports about the adapter.
    pub fn info(&self) -> &wgpu::AdapterInfo {
        &self.info
    }

    /// The adapter's name, as the driver reports it.
    pub fn adapter_name(&self) -> &str {
        &self.info.name
    }

    /// Discrete, integrated, virtual, CPU (software) or other.
    pub fn device_type(&self) -> wgpu::DeviceType {
        self.info.device_type
    }

    /// True for a discrete or integrated GPU, false for software and unknown adapters.
    pub fn is_real_gpu(&self) -> bool {
        rank(self.info.device_type, Preference::Auto).is_some()
    }

    /// "name (device type, backend)", for logs and reports.
    pub fn describe(&self) -> String {
        format!(
            "{} ({}, {:?})",
            self.info.name,
            device_type_name(self.info.device_type),
            self.info.backend
        )
    }

    /// The device, for callers that allocate their own resources next to the grid's.
    pub fn device(&self) -> &wgpu::Device {
        &self.device
    }

    /// The first device error so far, as the grid's error.
    pub(crate) fn check(&self) -> Result<(), GridError> {
        let s = self.errors.lock().unwrap_or_else(|p| p.into_inner());
        match s.as_ref() {
            Some(m) => Err(backend_error(m.clone())),
            None => Ok(()),
        }
    }

    /// Blocks until every submitted pass has run (for timing, and before a read-back).
    pub fn wait(&self) -> Result<(), GridError> {
        self.check()?;
        if let Err(e) = self.device.poll(wgpu::PollType::Wait {
            submission_index: None,
            timeout: Some(WAIT_TIMEOUT),
        }) {
            // A device that hung once cannot be trusted with the belief again.
            record(&self.errors, format!("waiting for the device: {e}"));
        }
        self.check()
    }
}

pub(crate) fn backend_error(message: impl Into<String>) -> GridError {
    GridError::Backend {
        backend: "wgpu",
        message: message.into(),
    }
}
