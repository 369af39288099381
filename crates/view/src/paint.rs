//! Painting the viewer's UI (egui, with the volume frame as one of its textures) through
//! egui-wgpu: into a window's surface, or into an offscreen texture that is read back as a
//! screenshot, on any adapter (Mesa's software ones included), so the same frames are drawn in
//! a window and in tests.

use brickvol_gpu::{Gpu, GpuOptions};

use crate::app::{Blit, PANEL_FILL};

/// egui's tessellated output painted with egui-wgpu, over the volume frame copied into the
/// target first (a copy costs a memcpy; drawing it as an egui texture costs a textured, blended
/// full-view quad, ~70 ms a frame at 1280×800 on Mesa's software rasterizers).
pub struct Painter {
    renderer: egui_wgpu::Renderer,
    swizzled: Vec<u8>,
}

impl Painter {
    /// A painter for targets of `format`.
    pub fn new(device: &wgpu::Device, format: wgpu::TextureFormat) -> Painter {
        Painter {
            renderer: egui_wgpu::Renderer::new(
                device,
                format,
                egui_wgpu::RendererOptions {
                    dithering: false,
                    ..Default::default()
                },
            ),
            swizzled: Vec::new(),
        }
    }

    /// Paints `output` of `ctx` into each of `targets` (texture and view) of `size` pixels:
    /// cleared to the panels' colour, `blit` copied in (the targets take copies:
    /// `COPY_DST`), then the UI over it. A window's surface and, for a screenshot, a
    /// [`Target`] beside it.
    #[allow(clippy::too_many_arguments)]
    pub fn paint(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        targets: &[(&wgpu::Texture, &wgpu::TextureView)],
        size: [u32; 2],
        ctx: &egui::Context,
        mut output: egui::FullOutput,
        blit: Option<Blit<'_>>,
    ) {
        let fill = PANEL_FILL.to_normalized_gamma_f32().map(f64::from);
        let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("clear"),
        });
        for (_, view) in targets {
            enc.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("clear"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view,
                    resolve_target: None,
                    depth_slice: None,
                    ops: wgpu::Operations {
                        load: wgpu::LoadOp::Clear(wgpu::Color {
                            r: fill[0],
                            g: fill[1],
                            b: fill[2],
                            a: 1.0,
                        }),
                        store: wgpu::StoreOp::Store,
                    },
                })],
                depth_stencil_attachment: None,
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
        }
        queue.submit([enc.finish()]);
        if let Some(b) = blit {
            for (texture, _) in targets {
                self.copy(queue, texture, &b, size);
            }
        }
        let ppp = output.pixels_per_point;
        let mut textures = std::mem::take(&mut output.textures_delta);
        let jobs = ctx.tessellate(std::mem::take(&mut output.shapes), ppp);
        for (id, deltas) in textures.set.drain() {
            for delta in &deltas {
                self.renderer.update_texture(device, queue, id, delta);
            }
        }
        let screen = egui_wgpu::ScreenDescriptor {
            size_in_pixels: size,
            pixels_per_point: ppp,
        };
        let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("egui"),
        });
        let extra = self
            .renderer
            .update_buffers(device, queue, &mut enc, &jobs, &screen);
        for (_, view) in targets {
            let pass = enc.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("egui"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view,
                    resolve_target: None,
                    depth_slice: None,
                    ops: wgpu::Operations {
                        load: wgpu::LoadOp::Load,
                        store: wgpu::StoreOp::Store,
                    },
                })],
                depth_stencil_attachment: None,
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            self.renderer
                .render(&mut pass.forget_lifetime(), &jobs, &screen);
        }
        queue.submit(extra.into_iter().chain([enc.finish()]));
        for id in textures.free.drain() {
            self.renderer.free_texture(&id);
        }
    }

    /// Copies `b` into `texture` (of `size`), clipped to it, swizzled for BGRA targets.
    fn copy(&mut self, queue: &wgpu::Queue, texture: &wgpu::Texture, b: &Blit<'_>, size: [u32; 2]) {
        let w = b.size[0].min(size[0].saturating_sub(b.origin[0]));
        let h = b.size[1].min(size[1].saturating_sub(b.origin[1]));
        if w == 0 || h == 0 {
            return;
        }
        let bgra = matches!(
            texture.format(),
            wgpu::TextureFormat::Bgra8Unorm | wgpu::TextureFormat::Bgra8UnormSrgb
        );
        let data = if bgra {
            self.swizzled.clear();
            self.swizzled.extend(
                b.rgba
                    .chunks_exact(4)
                    .flat_map(|p| [p[2], p[1], p[0], p[3]]),
            );
            &self.swizzled[..]
        } else {
            b.rgba
        };
        queue.write_texture(
            wgpu::TexelCopyTextureInfo {
                texture,
                mip_level: 0,
                origin: wgpu::Origin3d {
                    x: b.origin[0],
                    y: b.origin[1],
                    z: 0,
                },
                aspect: wgpu::TextureAspect::All,
            },
            data,
            wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some(b.stride),
                rows_per_image: None,
            },
            wgpu::Extent3d {
                width: w,
                height: h,
                depth_or_array_layers: 1,
            },
        );
    }
}

/// A texture the UI is painted into and read back from (screenshots).
pub struct Target {
    texture: wgpu::Texture,
    view: wgpu::TextureView,
    size: [u32; 2],
}

impl Target {
    /// A target of `size` pixels in `format` (RGBA8 or BGRA8) on `device`.
    pub fn new(device: &wgpu::Device, size: [u32; 2], format: wgpu::TextureFormat) -> Target {
        let texture = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("viewer"),
            size: wgpu::Extent3d {
                width: size[0],
                height: size[1],
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT
                | wgpu::TextureUsages::COPY_SRC
                | wgpu::TextureUsages::COPY_DST,
            view_formats: &[],
        });
        let view = texture.create_view(&Default::default());
        Target {
            texture,
            view,
            size,
        }
    }

    /// The view painted into.
    pub fn view(&self) -> &wgpu::TextureView {
        &self.view
    }

    /// The texture painted into.
    pub fn texture(&self) -> &wgpu::Texture {
        &self.texture
    }

    /// The size in pixels.
    pub fn size(&self) -> [u32; 2] {
        self.size
    }

    /// What was painted last, as RGBA8 rows from the top (waits for the device).
    pub fn read(&self, gpu: &Gpu) -> Result<image::RgbaImage, String> {
        let [w, h] = self.size;
        let row = (w * 4).div_ceil(256) * 256;
        let d = gpu.device();
        let buffer = d.create_buffer(&wgpu::BufferDescriptor {
            label: Some("screenshot"),
            size: u64::from(row) * u64::from(h),
            usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        });
        let mut enc = d.create_command_encoder(&Default::default());
        enc.copy_texture_to_buffer(
            self.texture.as_image_copy(),
            wgpu::TexelCopyBufferInfo {
                buffer: &buffer,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(row),
                    rows_per_image: Some(h),
                },
            },
            wgpu::Extent3d {
                width: w,
                height: h,
                depth_or_array_layers: 1,
            },
        );
        gpu.queue().submit([enc.finish()]);
        let data = gpu
            .read_buffer(&buffer, "the viewer's screenshot")
            .map_err(|e| e.to_string())?;
        let bgra = matches!(
            self.texture.format(),
            wgpu::TextureFormat::Bgra8Unorm | wgpu::TextureFormat::Bgra8UnormSrgb
        );
        let mut out = Vec::with_capacity((w * h * 4) as usize);
        for y in 0..h as usize {
            let start = y * row as usize;
            for px in data[start..start + w as usize * 4].chunks_exact(4) {
                if bgra {
                    out.extend_from_slice(&[px[2], px[1], px[0], px[3]]);
                } else {
                    out.extend_from_slice(px);
                }
            }
        }
        image::RgbaImage::from_raw(w, h, out).ok_or_else(|| "screenshot size".to_string())
    }
}

/// A headless viewer surface: the UI painted into a [`Target`] on its own device.
pub struct Offscreen {
    gpu: Gpu,
    target: Target,
    painter: Painter,
    ctx: egui::Context,
    epoch: std::time::Instant,
}

/// The offscreen format: 8-bit RGBA in sRGB values (what a PNG holds).
const FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;

impl Offscreen {
    /// A surface of `size` pixels on the adapter `adapter` names (None: the best one).
    pub fn new(adapter: Option<&str>, size: [u32; 2]) -> Result<Offscreen, String> {
        let gpu = Gpu::new(&GpuOptions {
            adapter: adapter.map(str::to_owned),
            ..Default::default()
        })
        .map_err(|e| format!("cannot paint the viewer: {e}"))?;
        let max = gpu.limits().max_texture_dimension_2d;
        if size[0] == 0 || size[1] == 0 || size[0] > max || size[1] > max {
            return Err(format!(
                "window size {}x{}: give each side within 1..={max} (this adapter's largest texture)",
                size[0], size[1]
            ));
        }
        let target = Target::new(gpu.device(), size, FORMAT);
        let painter = Painter::new(gpu.device(), FORMAT);
        Ok(Offscreen {
            gpu,
            target,
            painter,
            ctx: egui::Context::default(),
            epoch: std::time::Instant::now(),
        })
    }

    /// The size in pixels.
    pub fn size(&self) -> [u32; 2] {
        self.target.size()
    }

    /// The painting adapter's label.
    pub fn adapter(&self) -> String {
        self.gpu.summary().label()
    }

    /// The UI's context (kept across sessions on this surface: the textures live in it).
    pub fn context(&self) -> &egui::Context {
        &self.ctx
    }

    /// When the surface was made: the UI's clock starts there (egui's time never goes back,
    /// across sessions on one surface too).
    pub fn epoch(&self) -> std::time::Instant {
        self.epoch
    }

    /// Paints `output` of the surface's context over `blit`.
    pub fn paint(&mut self, output: egui::FullOutput, blit: Option<Blit<'_>>) {
        let size = self.target.size();
        self.painter.paint(
            self.gpu.device(),
            self.gpu.queue(),
            &[(self.target.texture(), self.target.view())],
            size,
            &self.ctx,
            output,
            blit,
        );
    }

    /// What was painted last, as RGBA8 rows from the top.
    pub fn read(&self) -> Result<image::RgbaImage, String> {
        self.target.read(&self.gpu)
    }
}
