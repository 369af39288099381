//! `brickvol view`: scripted sessions offscreen and in a real window (Xvfb), their files and the
//! scene they save held to `render --scene`, and bad input refused before a window opens.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::common::{Out, bin, ct_store, fails, ok, s};

/// Runs `brickvol ARGS` with `env` set (and `unset` removed).
fn run_env(args: &[&str], env: &[(&str, &str)], unset: &[&str]) -> Out {
    let mut c = Command::new(bin());
    c.args(args);
    for (k, v) in env {
        c.env(k, v);
    }
    for k in unset {
        c.env_remove(k);
    }
    let o = c.output().expect("cannot run brickvol");
    Out {
        code: o.status.code(),
        stdout: String::from_utf8_lossy(&o.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&o.stderr).into_owned(),
    }
}

/// Whether an adapter can paint the viewer (`render --adapter list`); none: a failure under
/// `CI=true`, else the test says why it skips.
fn can_paint() -> bool {
    let o = crate::common::run(&["render", "--adapter", "list"]);
    let found = o.code == Some(0) && (o.stdout.contains("(vulkan)") || o.stdout.contains("(gl)"));
    if !found {
        let why = format!("no GPU adapter to paint the viewer (render --adapter list):\n{o}");
        assert!(std::env::var("CI").as_deref() != Ok("true"), "{why}");
        eprintln!("skipped: {why}");
    }
    found
}

/// A session that orbits, waits for the complete frame and writes a screenshot, the frame and
/// the scene into `dir`.
fn session(dir: &Path) -> PathBuf {
    let p = |n: &str| serde_json::to_string(s(&dir.join(n))).unwrap();
    let text = format!(
        r#"{{"size": [400, 300], "steps": [
            {{"action": {{"preset": "ct-bone"}}}},
            {{"drag": {{"from": [100, 100], "to": [140, 90], "steps": 3}}}},
            {{"wait": "complete"}},
            {{"screenshot": {}}},
            {{"frame_shot": {}}},
            {{"save_scene": {}}}
        ]}}"#,
        p("shot.png"),
        p("frame.png"),
        p("view.json")
    );
    let path = dir.join("session.json");
    std::fs::write(&path, text).unwrap();
    path
}

fn png(path: &Path) -> image::RgbImage {
    image::open(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .to_rgb8()
}

/// PSNR (dB, peak 255) of two 8-bit images of one size.
fn psnr8(a: &image::RgbImage, b: &image::RgbImage) -> f64 {
    assert_eq!(a.dimensions(), b.dimensions());
    let se: f64 = a
        .as_raw()
        .iter()
        .zip(b.as_raw())
        .map(|(x, y)| (f64::from(*x) - f64::from(*y)).powi(2))
        .sum();
    let mse = se / a.as_raw().len() as f64;
    10.0 * (255f64.powi(2) / mse.max(1e-12)).log10()
}

/// The frame a session ends on equals `render --scene` of the scene it saved.
fn check_outputs(dir: &Path, store: &Path) {
    let shot = png(&dir.join("shot.png"));
    assert_eq!(
        shot.dimensions(),
        (400, 300),
        "the screenshot is the window"
    );
    let frame = png(&dir.join("frame.png"));
    let rendered = dir.join("rendered.png");
    ok(&[
        "render",
        s(store),
        "--scene",
        s(&dir.join("view.json")),
        "-o",
        s(&rendered),
    ]);
    let p = psnr8(&frame, &png(&rendered));
    assert!(p >= 40.0, "viewer frame vs render --scene: {p:.1} dB");
}

#[test]
fn offscreen_sessions_on_either_renderer_end_on_the_frame_render_draws() {
    if !can_paint() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let store = ct_store(dir.path());
    for renderer in ["--cpu", "--gpu"] {
        let script = session(dir.path());
        let o = ok(&[
            "view",
            s(&store),
            "--script",
            s(&script),
            "--offscreen",
            renderer,
        ]);
        assert!(o.stderr.contains("session over"), "{o}");
        check_outputs(dir.path(), &store);
    }
    // --record: the session as a script that replays to the same frame.
    let script = session(dir.path());
    let rec = dir.path().join("rec.json");
    ok(&[
        "view",
        s(&store),
        "--script",
        s(&script),
        "--offscreen",
        "--cpu",
        "--record",
        s(&rec),
    ]);
    let mut replay: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&rec).unwrap()).unwrap();
    assert_eq!(replay["size"], serde_json::json!([400, 300]), "{replay}");
    let again = dir.path().join("again.png");
    replay["steps"]
        .as_array_mut()
        .unwrap()
        .push(serde_json::json!({ "frame_shot": s(&again) }));
    let replay_path = dir.path().join("replay.json");
    std::fs::write(&replay_path, replay.to_string()).unwrap();
    ok(&[
        "view",
        s(&store),
        "--script",
        s(&replay_path),
        "--offscreen",
        "--cpu",
    ]);
    let p = psnr8(&png(&again), &png(&dir.path().join("frame.png")));
    assert!(p >= 40.0, "replayed recording vs the session: {p:.1} dB");
    fails(
        &[
            "view",
            s(&store),
            "--script",
            s(&script),
            "--offscreen",
            "--record",
            s(&dir.path().join("rec.txt")),
        ],
        &["--record", "rec.txt", ".json"],
    );
}

/// A free X display number: no lock file and no socket.
fn free_display() -> u32 {
    (90..200)
        .find(|n| {
            !Path::new(&format!("/tmp/.X{n}-lock")).exists()
                && !Path::new(&format!("/tmp/.X11-unix/X{n}")).exists()
        })
        .expect("a free X display number")
}

/// Kills the X server when the test ends, pass or fail.
struct Server(std::process::Child);

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn a_real_window_under_xvfb_replays_the_session() {
    if !can_paint() {
        return;
    }
    let n = free_display();
    let server = Command::new("Xvfb")
        .args([
            format!(":{n}"),
            "-screen".into(),
            "0".into(),
            "1024x768x24".into(),
        ])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn();
    let server = match server {
        Ok(c) => Server(c),
        Err(e) => {
            let why = format!("cannot start Xvfb ({e}): run scripts/window-setup.sh");
            assert!(std::env::var("CI").as_deref() != Ok("true"), "{why}");
            eprintln!("skipped: {why}");
            return;
        }
    };
    let socket = PathBuf::from(format!("/tmp/.X11-unix/X{n}"));
    let started = std::time::Instant::now();
    while !socket.exists() && started.elapsed().as_secs() < 20 {
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    assert!(socket.exists(), "Xvfb :{n} did not start within 20 s");
    let dir = tempfile::tempdir().unwrap();
    let store = ct_store(dir.path());
    let script = session(dir.path());
    let display = format!(":{n}");
    let o = run_env(
        &["view", s(&store), "--script", s(&script), "--cpu"],
        &[("DISPLAY", &display)],
        &["WAYLAND_DISPLAY"],
    );
    drop(server);
    assert_eq!(o.code, Some(0), "view in a window under Xvfb:\n{o}");
    check_outputs(dir.path(), &store);
}

#[test]
fn bad_viewer_input_is_refused_before_a_window_opens() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    fails(
        &["view", s(&d.join("nope.bvol"))],
        &["cannot open", "nope.bvol"],
    );
    let store = ct_store(d);
    let st = s(&store);
    let bad = d.join("bad.json");
    std::fs::write(&bad, r#"{"steps": [{"jump": 3}]}"#).unwrap();
    fails(
        &["view", st, "--script", s(&bad), "--offscreen"],
        &["bad.json", "not a viewer session"],
    );
    std::fs::write(&bad, r#"{"steps": [{"key": "NoSuchKey"}]}"#).unwrap();
    fails(
        &["view", st, "--script", s(&bad), "--offscreen"],
        &["step 0", "key"],
    );
    // A session writing into the store, or one file twice, is refused before any work.
    let into = serde_json::to_string(s(&store.join("shot.png"))).unwrap();
    std::fs::write(&bad, format!(r#"{{"steps": [{{"screenshot": {into}}}]}}"#)).unwrap();
    fails(
        &["view", st, "--script", s(&bad), "--offscreen"],
        &["store"],
    );
    let twice = serde_json::to_string(s(&d.join("a.png"))).unwrap();
    std::fs::write(
        &bad,
        format!(r#"{{"steps": [{{"screenshot": {twice}}}, {{"frame_shot": {twice}}}]}}"#),
    )
    .unwrap();
    fails(
        &["view", st, "--script", s(&bad), "--offscreen"],
        &["same file"],
    );
    assert!(!d.join("a.png").exists());
    let scene = d.join("scene.json");
    std::fs::write(&scene, r#"{"step": -1}"#).unwrap();
    fails(&["view", st, "--scene", s(&scene)], &["step"]);
    fails(&["view", st, "--offscreen"], &["--script"]);
    // No window system: what to do instead.
    let o = run_env(&["view", st, "--cpu"], &[], &["DISPLAY", "WAYLAND_DISPLAY"]);
    assert_eq!(o.code, Some(2), "{o}");
    assert!(!o.stderr.contains("panicked"), "{o}");
    assert!(
        o.stderr.contains("Xvfb") && o.stderr.contains("--offscreen"),
        "{o}"
    );
}

/// `bench view` measures a short orbit on both renderers and writes its table: a row per
/// renderer whose orbit delivered frames and whose settled frame came; bad flags are refused.
#[test]
fn bench_view_reports_a_row_per_renderer() {
    if !can_paint() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let store = ct_store(dir.path());
    let out = dir.path().join("bench");
    let args = |frames: &'static str, more: &[&'static str]| {
        let mut a = vec![
            "bench".to_string(),
            "view".into(),
            "--store".into(),
            s(&store).into(),
            "--out".into(),
            s(&out).into(),
            "--size".into(),
            "640x480".into(),
            "--frames".into(),
            frames.into(),
        ];
        a.extend(more.iter().map(|m| m.to_string()));
        a
    };
    let a = args("6", &[]);
    let o = ok(&a.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(o.stdout.contains("| cpu [CPU] |"), "{o}");
    assert!(o.stdout.contains("| gpu ["), "{o}");
    let md = std::fs::read_to_string(out.join("view.md")).unwrap();
    for line in md
        .lines()
        .filter(|l| l.starts_with("| cpu") || l.starts_with("| gpu"))
    {
        let cells: Vec<&str> = line.split('|').map(str::trim).collect();
        // renderer, first frame ms, UI frames, p50, p95, max, max after 1st, frames to complete,
        // s, worker frames.
        let first: f64 = cells[2].parse().unwrap();
        assert!(first > 0.0, "the first frame came: {line}");
        let worker: u64 = cells[10].parse().unwrap();
        assert!(
            worker >= 2,
            "the orbit and the settled view delivered frames: {line}"
        );
    }
    let bad = args("6", &["--renderers", "tpu"]);
    fails(
        &bad.iter().map(String::as_str).collect::<Vec<_>>(),
        &["tpu", "cpu"],
    );
    let zero = args("0", &[]);
    fails(
        &zero.iter().map(String::as_str).collect::<Vec<_>>(),
        &["--frames 0"],
    );
}
