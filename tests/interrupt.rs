//! Issue 22: a batch run stopped by SIGINT or SIGTERM stops cleanly (the frames written are whole,
//! no temporary file or lock stays, `summary.json` says `stopped: "interrupted"`, the console says
//! what is intact and that a rerun resumes, the exit status is 130 or 143), and a rerun resumes. And
//! the output lock: of two runs started at the same instant on one folder, exactly one runs.
#![cfg(unix)]

use citrus_loc::camera::CameraIntrinsics;
use citrus_loc::synth::{SceneConfig, generate};
use std::io::BufRead;
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("citrus_interrupt_{name}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

/// `n` generated 640x480 frames in `dir` (rgb/, depth/, camera.json).
fn frames(dir: &Path, n: u64) {
    let camera = CameraIntrinsics { fx_px: 530.0, fy_px: 530.0, cx_px: 320.0, cy_px: 240.0, width: 640, height: 480 };
    for i in 0..n {
        let cfg = SceneConfig { seed: 90 + i, n_fruit: 4, diameter_px: (60.0, 90.0), camera, ..Default::default() };
        generate(&cfg).expect("scene").write_to_dir(dir, &format!("f{i:02}")).expect("write");
    }
}

fn command(src: &Path, out: &Path) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_citrus-loc"));
    c.args(["run", "--backend", "cpu", "--overlays", "depth"]);
    c.arg("--rgb").arg(src.join("rgb")).arg("--depth").arg(src.join("depth"));
    c.arg("--camera").arg(src.join("camera.json")).arg("--out").arg(out);
    c
}

/// Starts a run and returns it once its first frame is reported, with the lines read so far
/// and a channel of the rest.
// The child is handed back to the caller, which waits for it.
#[allow(clippy::zombie_processes)]
fn start_and_wait_first_frame(src: &Path, out: &Path) -> (Child, std::sync::mpsc::Receiver<String>) {
    let mut child = command(src, out).stdout(Stdio::null()).stderr(Stdio::piped()).spawn().expect("spawn");
    let err = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for l in std::io::BufReader::new(err).lines().map_while(|l| l.ok()) {
            let _ = tx.send(l);
        }
    });
    let t0 = Instant::now();
    loop {
        let l = rx.recv_timeout(Duration::from_secs(120)).expect("a progress line");
        if l.contains("] 1/") {
            return (child, rx);
        }
        assert!(t0.elapsed() < Duration::from_secs(120), "no frame reported");
    }
}

fn wait(mut child: Child, rx: std::sync::mpsc::Receiver<String>) -> (std::process::ExitStatus, String) {
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(t0.elapsed() < Duration::from_secs(120), "the run did not stop");
        std::thread::sleep(Duration::from_millis(20));
    };
    std::thread::sleep(Duration::from_millis(100));
    (status, rx.try_iter().collect::<Vec<_>>().join("\n"))
}

fn json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))).expect("JSON")
}

/// Files of `out` that a run leaves only while it runs: the lock and temporary files.
fn leftovers(out: &Path) -> Vec<String> {
    std::fs::read_dir(out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect()
}

fn interrupted_run_resumes(sig: i32, code: i32, name: &str) {
    let dir = tmp(name);
    let (src, out) = (dir.join("src"), dir.join("out"));
    let n = 16;
    frames(&src, n);
    let (child, rx) = start_and_wait_first_frame(&src, &out);
    // SAFETY: a signal to our own child.
    assert_eq!(unsafe { libc::kill(child.id() as i32, sig) }, 0);
    let (status, err) = wait(child, rx);
    assert_eq!(status.code(), Some(code), "{err}");
    let s = json(&out.join("summary.json"));
    assert_eq!(s["stopped"], "interrupted", "{s}");
    let processed = s["processed"].as_u64().unwrap();
    assert!(processed >= 1 && processed < n, "{s}");
    assert!(err.contains(&format!("{processed} finished frames are intact")), "{err}");
    assert!(err.contains("rerun the same command to resume"), "{err}");
    assert!(leftovers(&out).is_empty(), "left behind: {:?}", leftovers(&out));
    // Every frame JSON there is whole.
    let written: Vec<PathBuf> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "json") && !p.ends_with("summary.json"))
        .collect();
    assert_eq!(written.len() as u64, processed);
    for p in &written {
        assert!(json(p)["fruits"].is_array());
    }
    // The rerun resumes: the frames written are skipped, the rest done.
    let o = command(&src, &out).output().expect("rerun");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s = json(&out.join("summary.json"));
    assert_eq!((s["skipped"].as_u64(), s["processed"].as_u64()), (Some(processed), Some(n - processed)), "{s}");
    assert!(s.get("stopped").is_none());
}

#[test]
fn sigint_stops_a_run_cleanly_and_a_rerun_resumes() {
    interrupted_run_resumes(libc::SIGINT, 130, "int");
}

#[test]
fn sigterm_stops_a_run_cleanly_and_a_rerun_resumes() {
    interrupted_run_resumes(libc::SIGTERM, 143, "term");
}

#[test]
fn a_second_signal_kills_at_once() {
    let dir = tmp("twice");
    let (src, out) = (dir.join("src"), dir.join("out"));
    frames(&src, 12);
    let (child, rx) = start_and_wait_first_frame(&src, &out);
    let pid = child.id() as i32;
    // SAFETY: signals to our own child.
    unsafe {
        libc::kill(pid, libc::SIGINT);
        std::thread::sleep(Duration::from_millis(30));
        libc::kill(pid, libc::SIGINT);
    }
    let (status, err) = wait(child, rx);
    // Killed by the second signal, unless the first stop was already complete.
    assert!(status.signal() == Some(libc::SIGINT) || status.code() == Some(130), "{status:?} {err}");
}

#[test]
fn of_two_runs_started_at_once_on_one_folder_exactly_one_runs() {
    let dir = tmp("lock");
    let src = dir.join("src");
    frames(&src, 2);
    // Eight pairs, all started at once, each pair on its own folder.
    let outs: Vec<PathBuf> = (0..8).map(|i| dir.join(format!("out{i}"))).collect();
    let spawn = |out: &Path| command(&src, out).stdout(Stdio::null()).stderr(Stdio::piped()).spawn().expect("spawn");
    let children: Vec<(Child, Child)> = outs.iter().map(|o| (spawn(o), spawn(o))).collect();
    for (round, (a, b)) in children.into_iter().enumerate() {
        let (a, b) = (a.wait_with_output().unwrap(), b.wait_with_output().unwrap());
        let in_use = |o: &std::process::Output| String::from_utf8_lossy(&o.stderr).contains("is in use by citrus-loc");
        let ran = [&a, &b].iter().filter(|o| o.status.success()).count();
        let refused = [&a, &b].iter().filter(|o| in_use(o)).count();
        assert_eq!(
            (ran, refused),
            (1, 1),
            "pair {round}: {}\n---\n{}",
            String::from_utf8_lossy(&a.stderr),
            String::from_utf8_lossy(&b.stderr)
        );
        assert!(leftovers(&outs[round]).is_empty(), "pair {round}: {:?}", leftovers(&outs[round]));
    }
}
