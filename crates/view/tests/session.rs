//! Scripted sessions of the viewer, offscreen through egui-wgpu on a software adapter, on the
//! wgpu renderer (every adapter present) and on the CPU one: a scripted orbit changes the
//! image, a transfer function edit changes it, and the refined final frame equals
//! `brickvol_render::render` of the scene the session saved at PSNR ≥ 40 dB. Adapters are found
//! at run time; none found: under `CI=true` the test fails, elsewhere it says why it skipped.

use std::sync::{Arc, Mutex};

use brickvol_gpu::device::backend_name;
use brickvol_gpu::{GpuOptions, list_adapters};
use brickvol_render::{Image, Scene};
use brickvol_store::{BuildOptions, NoProgress, Store, StoreOptions, build};
use brickvol_view::{Backend, Engine, Offscreen, Player, Script, Viewer, run_offscreen};

/// One session at a time: the software adapters share the machine's cores.
static SERIAL: Mutex<()> = Mutex::new(());

fn ct_store(dir: &std::path::Path) -> Arc<Store> {
    let mut r = brickvol_synthetic::dataset("ct-phantom", Some([48, 48, 64]), 0).unwrap();
    let out = dir.join("ct.bvol");
    let opts = BuildOptions {
        brick: 16,
        ..Default::default()
    };
    build(r.as_mut(), &out, &opts, &NoProgress).unwrap();
    Arc::new(
        Store::open_with(
            &out,
            &StoreOptions {
                cache_bytes: 64 << 20,
            },
        )
        .unwrap(),
    )
}

/// `"vulkan:NAME"` for each adapter here; none: a failure under `CI=true`, else empty.
fn adapters() -> Vec<String> {
    let all: Vec<String> = list_adapters(&GpuOptions::default())
        .into_iter()
        .map(|a| format!("{}:{}", backend_name(a.backend), a.name))
        .collect();
    if all.is_empty() {
        assert!(
            std::env::var("CI").as_deref() != Ok("true"),
            "no GPU adapter to paint the viewer on: install Mesa (scripts/gpu-setup.sh)"
        );
        eprintln!("skipped: no GPU adapter to paint the viewer on");
    }
    all
}

fn psnr(a: &Image, b: &Image) -> f64 {
    assert_eq!(
        (a.width, a.height),
        (b.width, b.height),
        "frame sizes differ"
    );
    let mut se = 0f64;
    for (p, q) in a.pixels.iter().zip(&b.pixels) {
        for c in 0..3 {
            let d = f64::from(p[c].clamp(0.0, 1.0) - q[c].clamp(0.0, 1.0));
            se += d * d;
        }
    }
    let mse = se / (3 * a.pixels.len()) as f64;
    if mse == 0.0 {
        f64::INFINITY
    } else {
        10.0 * (1.0 / mse).log10()
    }
}

/// What every session test starts from: the lock that runs them one at a time, the adapters
/// (the first paints), a folder; `None` (skipped) where no adapter is found outside CI.
fn setup() -> Option<(
    std::sync::MutexGuard<'static, ()>,
    Vec<String>,
    tempfile::TempDir,
)> {
    let one = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let adapters = adapters();
    if adapters.is_empty() {
        return None;
    }
    Some((one, adapters, tempfile::tempdir().unwrap()))
}

/// The outputs of a session, in order.
type Outputs = Vec<Vec<u8>>;

fn session(store: &Arc<Store>, backend: &Backend, paint: &str, script: &str) -> (Viewer, Outputs) {
    let (viewer, outputs, _) = run(store, backend, paint, script, false);
    (viewer, outputs)
}

/// A session from the bone preset, its outputs and figures; `record`: the viewer records it.
fn run(
    store: &Arc<Store>,
    backend: &Backend,
    paint: &str,
    script: &str,
    record: bool,
) -> (Viewer, Outputs, brickvol_view::SessionStats) {
    let script = Script::from_json(script, "test session").unwrap();
    let size = script.size.unwrap();
    let engine = Engine::start(store.clone(), backend, Arc::new(|| {})).unwrap();
    let scene = Scene {
        preset: Some("ct-bone".into()),
        ..Default::default()
    };
    let mut viewer = Viewer::new(engine, &scene).unwrap();
    viewer.record(record);
    let mut surface = Offscreen::new(Some(paint), size).unwrap();
    let mut outputs: Outputs = vec![Vec::new(); script.outputs().len()];
    let mut player = Player::new(script);
    let mut write = |i: usize, b: Vec<u8>| {
        outputs[i] = b;
        Ok(())
    };
    let stats = run_offscreen(&mut viewer, &mut player, &mut surface, &mut write).unwrap();
    (viewer, outputs, stats)
}

fn decode(png: &[u8]) -> image::RgbImage {
    image::load_from_memory(png).unwrap().to_rgb8()
}

/// Pixels that differ between two screenshots.
fn changed(a: &image::RgbImage, b: &image::RgbImage) -> usize {
    a.pixels().zip(b.pixels()).filter(|(p, q)| p != q).count()
}

const SCRIPT: &str = r#"{"size": [480, 360], "steps": [
    {"wait": "complete"},
    {"screenshot": "start.png"},
    {"drag": {"from": [120, 120], "to": [170, 110], "steps": 4}},
    {"wait": "complete"},
    {"screenshot": "orbited.png"},
    {"action": {"move_point": {"index": 1, "value": 300, "opacity": 0.9}}},
    {"wait": "complete"},
    {"screenshot": "edited.png"},
    {"save_scene": "view.json"}
]}"#;

fn check(store: &Arc<Store>, backend: &Backend, paint: &str) {
    let (viewer, out) = session(store, backend, paint, SCRIPT);
    let (start, orbited, edited) = (decode(&out[0]), decode(&out[1]), decode(&out[2]));
    assert_eq!(start.dimensions(), (480, 360));
    let n = (480 * 360) as usize;
    let orbit = changed(&start, &orbited);
    let edit = changed(&orbited, &edited);
    assert!(
        orbit > n / 100,
        "{backend:?}: the orbit changed {orbit} pixels of {n}"
    );
    assert!(
        edit > n / 100,
        "{backend:?}: the TF edit changed {edit} pixels of {n}"
    );
    // The saved scene, re-rendered by the CPU renderer, is the viewer's final frame.
    let scene = Scene::from_json(std::str::from_utf8(&out[3]).unwrap(), "view.json").unwrap();
    let r = scene.resolve(store).unwrap();
    let (reference, _) = brickvol_render::render(store, &r.camera, &r.tf, &r.options).unwrap();
    let fin = viewer
        .settled()
        .expect("the session ended on a complete frame");
    let p = psnr(&fin.image, &reference);
    assert!(
        p >= 40.0,
        "{backend:?}: final frame vs render --scene: {p:.1} dB"
    );
    eprintln!("{backend:?}: orbit {orbit} px, edit {edit} px, final {p:.1} dB");
}

#[test]
fn scripted_sessions_orbit_edit_and_end_on_the_render_of_their_scene() {
    let Some((_one, adapters, dir)) = setup() else {
        return;
    };
    let paint = &adapters[0];
    let store = ct_store(dir.path());
    check(&store, &Backend::Cpu { decode_threads: 2 }, paint);
    for a in &adapters {
        store.cache().clear();
        check(
            &store,
            &Backend::Gpu {
                adapter: Some(a.clone()),
                budget_bytes: 32 << 20,
            },
            paint,
        );
    }
}

/// The `mpr` layout: the four panes show the slices through the cursor, the axial one equal to
/// `brickvol_render::slice` of that voxel layer with the same window (grey bytes), its axes
/// anatomical (the phantom is LPI: the patient's left to the image's right, the back down); a
/// drag in the coronal pane moves the cursor within that plane, and the axial slice follows it.
#[test]
fn mpr_panes_show_the_slices_through_the_cursor() {
    use brickvol_render::{Plane, SliceOptions, Window, slice};
    use brickvol_view::mpr::Pane;
    use brickvol_volume::Direction;
    let Some((_one, adapters, dir)) = setup() else {
        return;
    };
    let paint = &adapters[0];
    let store = ct_store(dir.path());
    let layout = store.layout();
    let voxel = [24usize, 20, 30];
    let cursor = layout.level_to_world(0, voxel.map(|v| v as f64));
    let script = format!(
        r#"{{"size": [640, 400], "steps": [
        {{"action": {{"panels": false}}}},
        {{"action": {{"layout": "mpr"}}}},
        {{"action": {{"cursor": [{}, {}, {}]}}}},
        {{"wait": "complete"}},
        {{"screenshot": "mpr.png"}}
    ]}}"#,
        cursor[0], cursor[1], cursor[2]
    );
    let backend = Backend::Cpu { decode_threads: 2 };
    let (viewer, out) = session(&store, &backend, paint, &script);
    assert!(viewer.slices_settled());
    let shot = decode(&out[0]);
    let axial = viewer.slice_image(Pane::Axial).expect("an axial slice");
    assert_eq!(axial.level, 0, "a 48 × 48 slice fits its pane at level 0");
    let o = store.orientation().expect("the phantom is oriented");
    let dir_of = |v: [f64; 3]| o.nearest(v).unwrap().0;
    assert_eq!(dir_of(axial.frame.u), Direction::Left);
    assert_eq!(dir_of(axial.frame.v), Direction::Posterior);
    let direct = slice(
        &store,
        &Plane::axis(layout, 0, 2, voxel[2]).unwrap(),
        &SliceOptions {
            level: 0,
            pixel: None,
            orientation: Some(o),
        },
    )
    .unwrap();
    let window = Window::of_range(store.manifest().value_range.unwrap());
    let grey: Vec<u8> = axial.rgba.chunks(4).map(|p| p[0]).collect();
    assert_eq!((axial.frame.width, axial.frame.height), (48, 48));
    assert_eq!(grey, direct.to_grey8(&window), "the axial pane's pixels");
    let coronal = viewer.slice_image(Pane::Coronal).expect("a coronal slice");
    assert_eq!(dir_of(coronal.frame.v), Direction::Inferior, "head up");
    for pane in Pane::ALL {
        let img = viewer.slice_image(pane).unwrap();
        assert!(
            img.complete && img.rgba.chunks(4).any(|p| p[0] > 0),
            "{pane:?}"
        );
        // Its level is the finest whose slice has at most twice the pane's pixels a side.
        let (_, [w, h]) = viewer.pane_rect(pane, 1.0).unwrap();
        let (w, h) = (2.0 * w.round(), 2.0 * h.round());
        let fits = |f: &brickvol_render::SliceFrame| f.width as f32 <= w && f.height as f32 <= h;
        assert!(
            fits(&img.frame),
            "{pane:?} level {}: {:?}",
            img.level,
            img.frame
        );
        if img.level > 0 {
            let plane = Plane::new(img.frame.world(0.0, 0.0), img.frame.normal);
            let finer = brickvol_render::SliceFrame::new(
                layout,
                &plane,
                &SliceOptions {
                    level: img.level - 1,
                    pixel: None,
                    orientation: Some(o),
                },
            )
            .unwrap();
            assert!(!fits(&finer), "{pane:?}: level {} would fit", img.level - 1);
        }
    }
    // The slices are on screen: the right half of the shot is not all background.
    let right: usize = (320..640)
        .flat_map(|x| (0..400).map(move |y| (x, y)))
        .filter(|&(x, y)| shot.get_pixel(x, y).0 != [0, 0, 0])
        .count();
    assert!(
        right > 320 * 400 / 10,
        "{right} lit pixels in the slice panes"
    );

    // Drag in the coronal pane (top right): the cursor moves within the coronal plane.
    let ([x, y], [w, h]) = viewer.pane_rect(Pane::Coronal, 1.0).unwrap();
    let (cx, cy) = (x + w / 2.0, y + h / 2.0);
    let script = format!(
        r#"{{"size": [640, 400], "steps": [
        {{"action": {{"panels": false}}}},
        {{"action": {{"layout": "mpr"}}}},
        {{"action": {{"cursor": [{}, {}, {}]}}}},
        {{"wait": "complete"}},
        {{"drag": {{"from": [{cx}, {cy}], "to": [{}, {}], "steps": 3}}}},
        {{"wait": "complete"}}
    ]}}"#,
        cursor[0],
        cursor[1],
        cursor[2],
        cx + w / 5.0,
        cy - h / 5.0
    );
    let (viewer, _) = session(&store, &backend, paint, &script);
    let moved = viewer.cursor();
    // LPI: the coronal plane's normal is y; x and z change, y does not.
    assert!(
        (moved[1] - cursor[1]).abs() < 1e-6,
        "{moved:?} vs {cursor:?}"
    );
    assert!(
        moved[0] > cursor[0] + 1.0,
        "right on screen is the patient's left, +x: {moved:?}"
    );
    assert!(
        moved[2] < cursor[2] - 1.0,
        "up on screen is the head, −z: {moved:?}"
    );
    let axial = viewer.slice_image(Pane::Axial).unwrap();
    assert!(
        (axial.frame.origin[2] - moved[2]).abs() < 1e-6,
        "the axial slice follows"
    );
}

/// A scripted session extracts the surface of its isovalue in the background (the wait for
/// completion includes it) into the file named, the same surface `brickvol_iso` makes.
#[test]
fn sessions_extract_the_isosurface_in_the_background() {
    let Some((_one, adapters, dir)) = setup() else {
        return;
    };
    let paint = &adapters[0];
    let store = ct_store(dir.path());
    let path = dir.path().join("bone.ply");
    let script = format!(
        r#"{{"size": [480, 360], "steps": [
        {{"action": {{"mode": "iso"}}}},
        {{"action": {{"iso": 300}}}},
        {{"action": {{"extract": {{"path": {:?}, "level": 1}}}}}},
        {{"wait": "complete"}}
    ]}}"#,
        path.display().to_string()
    );
    let (viewer, _) = session(&store, &Backend::Cpu { decode_threads: 2 }, paint, &script);
    let done = viewer
        .extracted()
        .expect("the extraction finished before the session ended")
        .as_ref()
        .unwrap();
    let (want, _) = brickvol_iso::isosurface(
        &store,
        &brickvol_iso::IsoOptions {
            iso: 300.0,
            level: 1,
            ..Default::default()
        },
    )
    .unwrap();
    assert!(!want.triangles.is_empty());
    assert_eq!(done.triangles, want.triangles.len());
    let mut r = std::io::BufReader::new(std::fs::File::open(&path).unwrap());
    let got = brickvol_iso::read_mesh(&mut r, brickvol_iso::MeshFormat::PlyBinary).unwrap();
    assert_eq!(got.triangles, want.triangles);
}

/// A damaged brick shows as missing, with its error on screen, on every renderer: the session
/// ends on a complete frame (nothing else is missing), the frame reports the brick and its error,
/// and the picture is the undamaged one but for that brick, drawn from its coarser ancestor.
#[test]
fn a_damaged_brick_shows_as_missing_not_as_a_failure() {
    let Some((_one, adapters, dir)) = setup() else {
        return;
    };
    let paint = &adapters[0];
    let sound = ct_store(dir.path());
    // A level-0 brick in the middle of the body, where the bone preset draws.
    let key = brickvol_store::BrickKey {
        level: 0,
        coord: [1, 1, 2],
    };
    let rec = *sound.record(key).unwrap();
    assert!(rec.length > 0 && !rec.is_uniform());
    let script = r#"{"size": [320, 240], "steps": [
        {"wait": "complete"},
        {"frame_shot": "frame.png"}
    ]}"#;
    let (viewer, _) = session(&sound, &Backend::Cpu { decode_threads: 2 }, paint, script);
    let reference = viewer.settled().unwrap().image.clone();
    drop(viewer);
    let path = sound.path().to_path_buf();
    drop(sound);
    let data = path.join("data.bin");
    let mut bytes = std::fs::read(&data).unwrap();
    bytes[rec.offset as usize + rec.length as usize / 2] ^= 0x5a;
    std::fs::write(&data, bytes).unwrap();
    let store = Arc::new(Store::open(&path).unwrap());
    // Without the viewer's option, both renderers fail on it (render must not hide damage).
    let scene = Scene {
        preset: Some("ct-bone".into()),
        size: Some([320, 240]),
        ..Default::default()
    };
    let r = scene.resolve(&store).unwrap();
    assert!(!r.options.damaged_as_missing);
    let e = brickvol_render::render(&store, &r.camera, &r.tf, &r.options).unwrap_err();
    assert!(e.to_string().contains("checksum"), "CPU: {e}");
    for a in &adapters {
        store.cache().clear();
        let gpu = brickvol_gpu::Gpu::new(&GpuOptions {
            adapter: Some(a.clone()),
            ..Default::default()
        })
        .unwrap();
        let mut g = brickvol_gpu::GpuRenderer::new(gpu, store.clone(), Default::default()).unwrap();
        let e = g.frame(&r.camera, &r.tf, &r.options, true).unwrap_err();
        assert!(e.to_string().contains("checksum"), "{a}: {e}");
    }
    let mut backends = vec![Backend::Cpu { decode_threads: 2 }];
    backends.extend(adapters.iter().map(|a| Backend::Gpu {
        adapter: Some(a.clone()),
        budget_bytes: 32 << 20,
    }));
    for backend in &backends {
        store.cache().clear();
        let (viewer, _) = session(&store, backend, paint, script);
        assert_eq!(viewer.error(), None, "{backend:?}");
        let fin = viewer
            .settled()
            .unwrap_or_else(|| panic!("{backend:?}: no complete frame"));
        assert!(
            fin.stats.bricks_damaged >= 1,
            "{backend:?}: {:?}",
            fin.stats
        );
        let damage = fin.stats.damage.as_deref().unwrap_or("");
        assert!(damage.contains("brick"), "{backend:?}: {damage}");
        let p = psnr(&fin.image, &reference);
        eprintln!("{backend:?}: damaged frame vs sound frame {p:.1} dB; {damage}");
        assert!(p.is_finite() && p >= 25.0, "{backend:?}: {p:.1} dB");
    }
}

/// A recorded session replays to the same view: drags, the wheel, keys and panel actions are
/// recorded as the actions they amount to, and the recording played in a fresh viewer ends on
/// the same state (orbit, zoom, pan, mode, transfer function) and the same scene.
#[test]
fn a_recorded_session_replays_to_the_same_view() {
    let Some((_one, adapters, dir)) = setup() else {
        return;
    };
    let paint = &adapters[0];
    let store = ct_store(dir.path());
    let play = |script: &str, record: bool| {
        let (viewer, _, stats) = run(
            &store,
            &Backend::Cpu { decode_threads: 2 },
            paint,
            script,
            record,
        );
        (viewer, stats)
    };
    let (live, stats) = play(
        r#"{"size": [480, 360], "steps": [
        {"drag": {"from": [100, 100], "to": [160, 80], "steps": 5}},
        {"scroll": {"at": [120, 120], "delta": 60}},
        {"drag": {"from": [100, 100], "to": [90, 130], "button": "secondary", "steps": 3}},
        {"key": "ArrowLeft"},
        {"action": {"preset": "ct-bone"}},
        {"action": {"move_point": {"index": 1, "value": 250, "opacity": 0.7}}},
        {"action": {"move_point": {"index": 1, "value": 280, "opacity": 0.8}}},
        {"action": {"mode": "mip"}},
        {"wait": "complete"}
    ]}"#,
        true,
    );
    let recorded = stats.recorded.expect("a recording");
    assert!(
        recorded.contains("\"orbit\"") && recorded.contains("\"zoom\""),
        "{recorded}"
    );
    let (replayed, stats) = play(&recorded, false);
    assert_eq!(stats.recorded, None);
    let (a, b) = (live.state(), replayed.state());
    assert!(
        (a.azimuth - b.azimuth).abs() < 1e-3,
        "{} vs {}",
        a.azimuth,
        b.azimuth
    );
    assert!((a.elevation - b.elevation).abs() < 1e-3);
    assert!((a.zoom / b.zoom - 1.0).abs() < 1e-4);
    for k in 0..3 {
        assert!(
            (a.pan[k] - b.pan[k]).abs() < 1e-3 * (1.0 + a.pan[k].abs()),
            "pan"
        );
    }
    assert_ne!(a.pan, [0.0; 3], "the right-drag panned");
    assert_eq!((a.mode, &a.tf), (b.mode, &b.tf));
    assert_eq!(a.tf.points()[1].value, 280.0);
}

/// The 2D transfer function: set by its action it changes the frame, and the refined frame equals
/// `render` of the saved scene (which carries the function); a drag on a widget in the 2D editor
/// moves it by the drag, in the plot's units.
#[test]
fn the_2d_transfer_function_edits_the_frame_and_its_scene() {
    let Some((_one, adapters, dir)) = setup() else {
        return;
    };
    let paint = &adapters[0];
    let store = ct_store(dir.path());
    let tf2d = r#"{"kind": "2d", "widgets": [
        {"type": "box", "value": [300, 1500], "gradient": [20, 100000], "falloff": [150, 10],
         "rgba": [1.0, 0.9, 0.8, 0.7]}]}"#;
    let script = format!(
        r#"{{"size": [480, 360], "steps": [
        {{"wait": "complete"}},
        {{"frame_shot": "one.png"}},
        {{"action": {{"editor2d": true}}}},
        {{"action": {{"tf2d": {tf2d}}}}},
        {{"wait": "complete"}},
        {{"frame_shot": "two.png"}},
        {{"save_scene": "view.json"}}
    ]}}"#
    );
    let backend = Backend::Cpu { decode_threads: 2 };
    let (viewer, out) = session(&store, &backend, paint, &script);
    let (one, two) = (decode(&out[0]), decode(&out[1]));
    let n = (one.width() * one.height()) as usize;
    let c = changed(&one, &two);
    assert!(c > n / 100, "the 2D function changed {c} pixels of {n}");
    let scene = Scene::from_json(std::str::from_utf8(&out[2]).unwrap(), "view.json").unwrap();
    assert!(scene.tf2d.is_some(), "the scene keeps the 2D function");
    let r = scene.resolve(&store).unwrap();
    assert!(r.options.tf2d.is_some());
    let (reference, _) = brickvol_render::render(&store, &r.camera, &r.tf, &r.options).unwrap();
    let p = psnr(&viewer.settled().unwrap().image, &reference);
    assert!(p >= 40.0, "2D frame vs render --scene: {p:.1} dB");

    // Drag the box's middle 40 points to the right in the editor.
    let e = viewer.editor_2d();
    let (from, (per_v, _)) = (e.point(900.0, 60.0).unwrap(), e.scale().unwrap());
    let script = format!(
        r#"{{"size": [480, 360], "steps": [
        {{"action": {{"editor2d": true}}}},
        {{"action": {{"tf2d": {tf2d}}}}},
        {{"wait": "complete"}},
        {{"drag": {{"from": [{}, {}], "to": [{}, {}], "steps": 4}}}},
        {{"wait": {{"frames": 2}}}}
    ]}}"#,
        from[0],
        from[1],
        from[0] + 40.0,
        from[1]
    );
    let (viewer, _) = session(&store, &backend, paint, &script);
    let t = viewer.state().tf2d.as_ref().expect("a 2D function");
    let brickvol_render::Widget::Box(b) = t.widgets()[0] else {
        panic!("{t:?}")
    };
    let moved = b.value[0] - 300.0;
    assert!(
        (moved - 40.0 * per_v).abs() <= 0.05 * 40.0 * per_v,
        "moved {moved} for 40 points of {per_v} each"
    );
    assert_eq!(b.value[1] - b.value[0], 1200.0, "a move keeps the width");
}
