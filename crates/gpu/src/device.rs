//! A headless wgpu device ([`Gpu`]): adapters listed and chosen by name or backend, only the
//! features the adapter has requested, and every wgpu error turned into a [`GpuError`].
//!
//! Backends come from wgpu's standard environment variable `WGPU_BACKEND` (a comma list such as
//! `gl`, `vulkan`, `vk,gl`); without it, Vulkan and GL. No window is involved: the instance is
//! made with [`wgpu::InstanceDescriptor::new_without_display_handle`], so on a machine without a
//! GPU the software adapters serve: Mesa's llvmpipe through EGL on the GL backend (nothing to
//! install beyond libegl-mesa0) and Mesa's lavapipe on Vulkan (`mesa-vulkan-drivers`, which
//! `scripts/gpu-setup.sh` installs).

use std::sync::{Arc, Mutex};

use crate::error::{GpuError, Result};

/// The optional features the renderer uses, requested where the adapter has them.
pub const WANTED: wgpu::Features = wgpu::Features::TEXTURE_FORMAT_16BIT_NORM
    .union(wgpu::Features::FLOAT32_FILTERABLE)
    .union(wgpu::Features::TIMESTAMP_QUERY)
    .union(wgpu::Features::TIMESTAMP_QUERY_INSIDE_ENCODERS)
    .union(wgpu::Features::SHADER_F16);

/// The backends searched without `WGPU_BACKEND`.
pub const DEFAULT_BACKENDS: wgpu::Backends = wgpu::Backends::VULKAN.union(wgpu::Backends::GL);

/// How to find the adapter.
#[derive(Clone, Debug, Default)]
pub struct GpuOptions {
    /// Backends to search; `None`: `WGPU_BACKEND` if set, else [`DEFAULT_BACKENDS`].
    pub backends: Option<wgpu::Backends>,
    /// Which adapter (`--adapter NAME`): a backend name (`vulkan`, `gl`, …) picks that backend's
    /// first adapter; `BACKEND:TEXT` or `TEXT` picks the first adapter whose name contains TEXT,
    /// case-insensitive. `None`: the best one ([`AdapterSummary::rank`]).
    pub adapter: Option<String>,
}

/// What an adapter is and offers: the facts the pool and the renderer choose by.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct AdapterSummary {
    /// The adapter's name, e.g. "llvmpipe (LLVM 15.0.6, 256 bits)".
    pub name: String,
    /// The backend it runs on.
    pub backend: wgpu::Backend,
    /// Discrete, integrated, CPU (software), …
    pub device_type: wgpu::DeviceType,
    /// Driver name and version, e.g. "llvmpipe" / "Mesa 22.3.6".
    pub driver: String,
    /// More about the driver.
    pub driver_info: String,
    /// The features of [`WANTED`] the adapter has (what a [`Gpu`] on it requests).
    pub features: wgpu::Features,
    /// Largest 3D texture edge.
    pub max_texture_3d: u32,
    /// Largest buffer.
    pub max_buffer_size: u64,
    /// Largest storage buffer binding.
    pub max_storage_binding: u64,
    /// Sampled textures per shader stage (bounds the number of pool atlases a shader binds).
    pub max_sampled_textures: u32,
}

impl AdapterSummary {
    fn of(adapter: &wgpu::Adapter) -> AdapterSummary {
        let info = adapter.get_info();
        let limits = adapter.limits();
        AdapterSummary {
            name: info.name,
            backend: info.backend,
            device_type: info.device_type,
            driver: info.driver,
            driver_info: info.driver_info,
            features: adapter.features() & WANTED,
            max_texture_3d: limits.max_texture_dimension_3d,
            max_buffer_size: limits.max_buffer_size,
            max_storage_binding: limits.max_storage_buffer_binding_size,
            max_sampled_textures: limits.max_sampled_textures_per_shader_stage,
        }
    }

    /// "NAME (backend)", how messages and `--adapter list` name it.
    pub fn label(&self) -> String {
        format!("{} ({})", self.name, backend_name(self.backend))
    }

    /// Whether R16Unorm/R16Snorm textures exist (native 16-bit voxels).
    pub fn has_norm16(&self) -> bool {
        self.features
            .contains(wgpu::Features::TEXTURE_FORMAT_16BIT_NORM)
    }

    /// Whether R32Float textures can be filtered.
    pub fn has_float32_filterable(&self) -> bool {
        self.features.contains(wgpu::Features::FLOAT32_FILTERABLE)
    }

    /// Whether timestamp queries exist (GPU timings).
    pub fn has_timestamps(&self) -> bool {
        self.features.contains(wgpu::Features::TIMESTAMP_QUERY)
    }

    /// Whether the adapter runs on the CPU (llvmpipe, lavapipe, SwiftShader, WARP).
    pub fn is_software(&self) -> bool {
        self.device_type == wgpu::DeviceType::Cpu
            || self.name.to_lowercase().contains("llvmpipe")
            || self.name.to_lowercase().contains("lavapipe")
    }

    /// Preference without a selector, lower first: a real GPU before a software one, Vulkan
    /// before GL among equals.
    pub fn rank(&self) -> (u8, u8) {
        let kind = match self.device_type {
            wgpu::DeviceType::DiscreteGpu => 0,
            wgpu::DeviceType::IntegratedGpu => 1,
            wgpu::DeviceType::VirtualGpu => 2,
            _ if !self.is_software() => 3,
            _ => 4,
        };
        let backend = match self.backend {
            wgpu::Backend::Vulkan | wgpu::Backend::Metal | wgpu::Backend::Dx12 => 0,
            _ => 1,
        };
        (kind, backend)
    }

    /// One line for `--adapter list`: label, kind, driver, and the facts the pool uses.
    pub fn describe(&self) -> String {
        let yes = |b: bool| if b { "yes" } else { "no" };
        format!(
            "{} — {:?}, driver {} {}; 3D textures up to {}, 16-bit norm {}, f32 filterable {}, \
             timestamps {}, f16 shaders {}",
            self.label(),
            self.device_type,
            self.driver,
            self.driver_info,
            self.max_texture_3d,
            yes(self.has_norm16()),
            yes(self.has_float32_filterable()),
            yes(self.has_timestamps()),
            yes(self.features.contains(wgpu::Features::SHADER_F16)),
        )
    }

    /// Whether `selector` (see [`GpuOptions::adapter`]) picks this adapter.
    pub fn matches(&self, selector: &str) -> bool {
        let s = selector.trim().to_lowercase();
        let backend = backend_name(self.backend);
        if let Some(b) = parse_backend(&s) {
            return b == self.backend;
        }
        let (want_backend, text) = match s.split_once(':') {
            Some((b, t)) if parse_backend(b).is_some() => (parse_backend(b), t),
            _ => (None, s.as_str()),
        };
        want_backend.is_none_or(|b| b == self.backend)
            && (self.name.to_lowercase().contains(text) || backend == text)
    }
}

/// wgpu's lower-case name of a backend ("vulkan", "gl", …), as `WGPU_BACKEND` spells it.
pub fn backend_name(b: wgpu::Backend) -> &'static str {
    match b {
        wgpu::Backend::Vulkan => "vulkan",
        wgpu::Backend::Gl => "gl",
        wgpu::Backend::Metal => "metal",
        wgpu::Backend::Dx12 => "dx12",
        wgpu::Backend::BrowserWebGpu => "webgpu",
        wgpu::Backend::Noop => "noop",
    }
}

fn parse_backend(s: &str) -> Option<wgpu::Backend> {
    Some(match s.trim() {
        "vulkan" | "vk" => wgpu::Backend::Vulkan,
        "gl" | "gles" | "opengl" => wgpu::Backend::Gl,
        "metal" | "mtl" => wgpu::Backend::Metal,
        "dx12" | "d3d12" => wgpu::Backend::Dx12,
        _ => return None,
    })
}

fn backends_label(b: wgpu::Backends) -> String {
    let names: Vec<&str> = [
        (wgpu::Backends::VULKAN, "vulkan"),
        (wgpu::Backends::GL, "gl"),
        (wgpu::Backends::METAL, "metal"),
        (wgpu::Backends::DX12, "dx12"),
        (wgpu::Backends::BROWSER_WEBGPU, "webgpu"),
    ]
    .into_iter()
    .filter(|(f, _)| b.contains(*f))
    .map(|(_, n)| n)
    .collect();
    if names.is_empty() {
        "(none)".to_owned()
    } else {
        names.join(", ")
    }
}

/// The backends to search and, when `WGPU_BACKEND` chose them, a note saying so.
fn backends_of(options: &GpuOptions) -> (wgpu::Backends, String) {
    if let Some(b) = options.backends {
        return (b, String::new());
    }
    match std::env::var("WGPU_BACKEND") {
        Ok(v) => (
            wgpu::Backends::from_comma_list(&v),
            format!(" (from WGPU_BACKEND={v})"),
        ),
        Err(_) => (DEFAULT_BACKENDS, String::new()),
    }
}

fn instance_of(
    backends: wgpu::Backends,
    display: Option<Box<dyn wgpu::wgt::WgpuHasDisplayHandle>>,
) -> wgpu::Instance {
    let mut desc = match display {
        Some(d) => wgpu::InstanceDescriptor::new_with_display_handle(d),
        None => wgpu::InstanceDescriptor::new_without_display_handle(),
    };
    desc.backends = backends;
    // Validation as the build configures it (on in debug and test builds), overridable through
    // WGPU_VALIDATION / WGPU_DEBUG; the GL backend's options from WGPU_GL_* as wgpu reads them.
    desc.flags = wgpu::InstanceFlags::default().with_env();
    desc.backend_options = desc.backend_options.with_env();
    wgpu::Instance::new(desc)
}

/// Every adapter on the backends of `options` (the selector is ignored), best first.
pub fn list_adapters(options: &GpuOptions) -> Vec<AdapterSummary> {
    let (backends, _) = backends_of(options);
    let instance = instance_of(backends, None);
    let mut all: Vec<AdapterSummary> = pollster::block_on(instance.enumerate_adapters(backends))
        .iter()
        .map(AdapterSummary::of)
        .collect();
    all.sort_by_key(AdapterSummary::rank);
    all
}

/// Errors the device reported outside any error scope, kept until [`Gpu::check`].
#[derive(Default)]
struct Uncaptured {
    errors: Vec<(ErrorKind, String)>,
    lost: Option<String>,
}

#[derive(Clone, Copy, Debug)]
enum ErrorKind {
    Validation,
    OutOfMemory,
    Internal,
}

fn kind_of(e: &wgpu::Error) -> ErrorKind {
    match e {
        wgpu::Error::OutOfMemory { .. } => ErrorKind::OutOfMemory,
        wgpu::Error::Validation { .. } => ErrorKind::Validation,
        wgpu::Error::Internal { .. } => ErrorKind::Internal,
    }
}

/// A wgpu device on one adapter, with its queue and what the adapter offers.
///
/// Every wgpu error comes back as a [`GpuError`]: work wrapped in [`Gpu::scoped`] reports its own,
/// anything else is collected by the device's uncaptured-error handler (installed here, replacing
/// wgpu's default panic) and returned by the next [`Gpu::check`].
pub struct Gpu {
    instance: wgpu::Instance,
    adapter: wgpu::Adapter,
    device: wgpu::Device,
    queue: wgpu::Queue,
    summary: AdapterSummary,
    limits: wgpu::Limits,
    uncaptured: Arc<Mutex<Uncaptured>>,
}

impl std::fmt::Debug for Gpu {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Gpu")
            .field("adapter", &self.summary)
            .finish()
    }
}

impl Gpu {
    /// Opens a device on the adapter `options` choose.
    pub fn new(options: &GpuOptions) -> Result<Gpu> {
        let (backends, _) = backends_of(options);
        Self::on(instance_of(backends, None), options, &|_| true)
    }

    /// Opens a device for a window: an instance connected to `display` (a winit
    /// `OwnedDisplayHandle`; GL needs it to present), on the adapter `options` choose among those
    /// `presents` accepts (the viewer asks whether it can present to the window's surface,
    /// made from [`Gpu::instance`] by the caller through `make_surface` before the choice).
    pub fn for_display<S>(
        options: &GpuOptions,
        display: Box<dyn wgpu::wgt::WgpuHasDisplayHandle>,
        make_surface: impl FnOnce(&wgpu::Instance) -> std::result::Result<S, String>,
        presents: impl Fn(&wgpu::Adapter, &S) -> bool,
    ) -> Result<(Gpu, S)> {
        let (backends, _) = backends_of(options);
        let instance = instance_of(backends, Some(display));
        let surface = make_surface(&instance).map_err(|message| GpuError::RequestDevice {
            adapter: "the window's surface".into(),
            message,
        })?;
        let gpu = Self::on(instance, options, &|a| presents(a, &surface))?;
        Ok((gpu, surface))
    }

    fn on(
        instance: wgpu::Instance,
        options: &GpuOptions,
        accept: &dyn Fn(&wgpu::Adapter) -> bool,
    ) -> Result<Gpu> {
        let (backends, env) = backends_of(options);
        let adapters: Vec<wgpu::Adapter> =
            pollster::block_on(instance.enumerate_adapters(backends))
                .into_iter()
                .filter(|a| accept(a))
                .collect();
        if adapters.is_empty() {
            return Err(GpuError::NoAdapter {
                backends: backends_label(backends),
                env,
            });
        }
        let mut ranked: Vec<(AdapterSummary, wgpu::Adapter)> = adapters
            .into_iter()
            .map(|a| (AdapterSummary::of(&a), a))
            .collect();
        ranked.sort_by_key(|(s, _)| s.rank());
        let chosen = match &options.adapter {
            None => ranked.into_iter().next(),
            Some(sel) => {
                let labels = ranked
                    .iter()
                    .map(|(s, _)| s.label())
                    .collect::<Vec<_>>()
                    .join("; ");
                let found = ranked.into_iter().find(|(s, _)| s.matches(sel));
                if found.is_none() {
                    return Err(GpuError::NoMatchingAdapter {
                        wanted: sel.clone(),
                        available: labels,
                    });
                }
                found
            }
        };
        let (summary, adapter) = chosen.expect("a non-empty list has a first adapter");
        Self::open(instance, adapter, summary)
    }

    /// Opens a device on `adapter`: its own limits (so the pool may use all of its 3D texture
    /// size), the wanted features it has, and an error handler that never panics.
    fn open(
        instance: wgpu::Instance,
        adapter: wgpu::Adapter,
        summary: AdapterSummary,
    ) -> Result<Gpu> {
        let limits = adapter.limits();
        let desc = wgpu::DeviceDescriptor {
            label: Some("brickvol"),
            required_features: summary.features,
            required_limits: limits.clone(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        };
        let (device, queue) = pollster::block_on(adapter.request_device(&desc)).map_err(|e| {
            GpuError::RequestDevice {
                adapter: summary.label(),
                message: e.to_string(),
            }
        })?;
        let uncaptured = Arc::new(Mutex::new(Uncaptured::default()));
        let sink = Arc::clone(&uncaptured);
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            if let Ok(mut u) = sink.lock() {
                u.errors.push((kind_of(&e), e.to_string()));
            }
        }));
        let sink = Arc::clone(&uncaptured);
        device.set_device_lost_callback(move |reason, message| {
            if let Ok(mut u) = sink.lock() {
                u.lost = Some(format!("{reason:?}: {message}"));
            }
        });
        Ok(Gpu {
            instance,
            adapter,
            device,
            queue,
            summary,
            limits,
            uncaptured,
        })
    }

    /// The device.
    pub fn device(&self) -> &wgpu::Device {
        &self.device
    }

    /// The queue.
    pub fn queue(&self) -> &wgpu::Queue {
        &self.queue
    }

    /// The adapter.
    pub fn adapter(&self) -> &wgpu::Adapter {
        &self.adapter
    }

    /// The instance.
    pub fn instance(&self) -> &wgpu::Instance {
        &self.instance
    }

    /// What the adapter is and offers.
    pub fn summary(&self) -> &AdapterSummary {
        &self.summary
    }

    /// The device's limits (the adapter's own).
    pub fn limits(&self) -> &wgpu::Limits {
        &self.limits
    }

    /// The features the device has (those of [`WANTED`] the adapter offers).
    pub fn features(&self) -> wgpu::Features {
        self.summary.features
    }

    /// Runs `f` inside validation, out-of-memory and internal error scopes and returns its result,
    /// or the first error wgpu reported while it ran (and anything uncaptured before it).
    ///
    /// Scopes are per thread in wgpu: call it on the thread that does the work.
    pub fn scoped<R>(&self, what: &str, f: impl FnOnce(&wgpu::Device) -> R) -> Result<R> {
        self.check(what)?;
        let oom = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let internal = self.device.push_error_scope(wgpu::ErrorFilter::Internal);
        let validation = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let r = f(&self.device);
        // Popped innermost first, as they were pushed.
        let errors = [
            pollster::block_on(validation.pop()),
            pollster::block_on(internal.pop()),
            pollster::block_on(oom.pop()),
        ];
        if let Some(e) = errors.into_iter().flatten().next() {
            return Err(self.error_of(kind_of(&e), what, e.to_string()));
        }
        self.check(what)?;
        Ok(r)
    }

    /// The first error the device reported outside a scope since the last call (all of them are
    /// taken), or a lost device.
    pub fn check(&self, what: &str) -> Result<()> {
        let mut u = match self.uncaptured.lock() {
            Ok(u) => u,
            Err(p) => p.into_inner(),
        };
        if let Some(message) = u.lost.clone() {
            return Err(GpuError::DeviceLost {
                adapter: self.summary.label(),
                message,
            });
        }
        let first = u.errors.drain(..).next();
        drop(u);
        match first {
            Some((kind, message)) => Err(self.error_of(kind, what, message)),
            None => Ok(()),
        }
    }

    fn error_of(&self, kind: ErrorKind, what: &str, message: String) -> GpuError {
        let (what, adapter) = (what.to_owned(), self.summary.label());
        match kind {
            ErrorKind::Validation => GpuError::Validation {
                what,
                adapter,
                message,
            },
            ErrorKind::OutOfMemory => GpuError::OutOfMemory {
                what,
                adapter,
                message,
            },
            ErrorKind::Internal => GpuError::Internal {
                what,
                adapter,
                message,
            },
        }
    }

    /// Blocks until every submitted command has finished (and map callbacks have run).
    pub fn wait(&self, what: &str) -> Result<()> {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| GpuError::Poll {
                what: what.to_owned(),
                adapter: self.summary.label(),
                message: e.to_string(),
            })?;
        self.check(what)
    }

    /// Copies `buffer` (which must have `MAP_READ`, or is copied through a staging buffer when
    /// it has `COPY_SRC`) back to the host. For tests and one-off readbacks: it waits for the
    /// device; a renderer's per-frame feedback must not.
    pub fn read_buffer(&self, buffer: &wgpu::Buffer, what: &str) -> Result<Vec<u8>> {
        let size = buffer.size();
        let staging = self.scoped(what, |d| {
            let staging = d.create_buffer(&wgpu::BufferDescriptor {
                label: Some("readback"),
                size,
                usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            let mut enc = d.create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("readback"),
            });
            enc.copy_buffer_to_buffer(buffer, 0, &staging, 0, size);
            self.queue.submit([enc.finish()]);
            staging
        })?;
        let (tx, rx) = std::sync::mpsc::channel();
        staging.slice(..).map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        self.wait(what)?;
        match rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => {
                return Err(GpuError::Map {
                    what: what.to_owned(),
                    message: e.to_string(),
                });
            }
            Err(_) => {
                return Err(GpuError::Map {
                    what: what.to_owned(),
                    message: "the map callback never ran".to_owned(),
                });
            }
        }
        let bytes = staging
            .slice(..)
            .get_mapped_range()
            .map_err(|e| GpuError::Map {
                what: what.to_owned(),
                message: e.to_string(),
            })?
            .to_vec();
        staging.unmap();
        Ok(bytes)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn summary(name: &str, backend: wgpu::Backend, ty: wgpu::DeviceType) -> AdapterSummary {
        AdapterSummary {
            name: name.to_owned(),
            backend,
            device_type: ty,
            driver: String::new(),
            driver_info: String::new(),
            features: wgpu::Features::empty(),
            max_texture_3d: 2048,
            max_buffer_size: 1 << 28,
            max_storage_binding: 1 << 27,
            max_sampled_textures: 16,
        }
    }

    #[test]
    fn selectors_pick_by_backend_and_name() {
        let vk = summary(
            "llvmpipe (LLVM 15.0.6, 256 bits)",
            wgpu::Backend::Vulkan,
            wgpu::DeviceType::Cpu,
        );
        let gl = summary(
            "llvmpipe (LLVM 15.0.6, 256 bits)",
            wgpu::Backend::Gl,
            wgpu::DeviceType::Other,
        );
        assert!(vk.matches("vulkan") && !gl.matches("vulkan"));
        assert!(gl.matches("GL") && !vk.matches("gl"));
        assert!(vk.matches("LLVMpipe") && gl.matches("llvmpipe"));
        assert!(gl.matches("gl:llvm") && !vk.matches("gl:llvm"));
        assert!(!vk.matches("nvidia"));
        // A software adapter ranks after a GPU, Vulkan before GL.
        let h100 = summary(
            "NVIDIA H100",
            wgpu::Backend::Vulkan,
            wgpu::DeviceType::DiscreteGpu,
        );
        let mut all = [gl.clone(), vk.clone(), h100.clone()];
        all.sort_by_key(AdapterSummary::rank);
        assert_eq!(all, [h100, vk, gl]);
    }

    #[test]
    #[cfg(not(target_vendor = "apple"))]
    fn no_adapter_names_the_fix() {
        // Metal does not exist on Linux: no adapter, whatever the machine has.
        let e = Gpu::new(&GpuOptions {
            backends: Some(wgpu::Backends::METAL),
            adapter: None,
        })
        .unwrap_err();
        let m = e.to_string();
        assert!(matches!(e, GpuError::NoAdapter { .. }), "{m}");
        for needle in [
            "apt-get install mesa-vulkan-drivers",
            "WGPU_BACKEND=gl",
            "drop --gpu",
        ] {
            assert!(m.contains(needle), "{m}");
        }
    }
}
