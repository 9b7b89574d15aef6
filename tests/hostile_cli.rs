//! Issue 10's hostile inputs that the library and `detect`/`eval detect`/`fit-dz`/`segment` handle,
//! each reproduced through the real binary.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_citrus-loc"))
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("citrus-loc-hostile-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Runs the binary with a deadline: a hang is a test failure, not a stuck test.
fn run(args: &[&std::ffi::OsStr], limit: Duration) -> Output {
    let mut child =
        bin().args(args).stdout(std::process::Stdio::piped()).stderr(std::process::Stdio::piped()).spawn().unwrap();
    let t0 = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if t0.elapsed() > limit {
            child.kill().unwrap();
            panic!("citrus-loc {args:?} ran past {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.wait_with_output().unwrap()
}

fn os<S: AsRef<std::ffi::OsStr> + ?Sized>(s: &S) -> &std::ffi::OsStr {
    s.as_ref()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn orange_frame(path: &Path) {
    let img = image::RgbImage::from_fn(160, 120, |x, y| {
        let (dx, dy) = (x as f32 - 80.0, y as f32 - 60.0);
        if dx * dx + dy * dy < 900.0 { image::Rgb([240, 130, 20]) } else { image::Rgb([40, 110, 40]) }
    });
    img.save(path).unwrap();
}

#[test]
fn fit_dz_on_a_diameter_of_1e200_fails_at_once_naming_the_row() {
    let dir = tmp("fit-1e200");
    let csv = dir.join("h.csv");
    std::fs::write(&csv, "dx,dy,dz\n1e200,70,60\n71,72,61\n73,70,62\n75,76,65\n60,61,55\n66,64,58\n").unwrap();
    let out = dir.join("dz.json");
    let o = run(&[os("fit-dz"), os("--csv"), csv.as_os_str(), os("--out"), out.as_os_str()], Duration::from_secs(30));
    let e = stderr(&o);
    assert!(!o.status.success(), "{e}");
    assert!(e.contains("h.csv") && e.contains("line 2") && e.contains("column dx"), "{e}");
    assert!(!out.exists(), "no model may be written");
}

#[test]
fn fit_dz_calls_a_nan_cell_not_a_number_and_an_empty_one_empty() {
    let dir = tmp("fit-nan");
    let csv = dir.join("n.csv");
    std::fs::write(&csv, "dx,dy,dz\n70,NaN,60\n71,72,61\n73,70,62\n75,76,65\n60,61,55\n").unwrap();
    let o = run(&[os("fit-dz"), os("--csv"), csv.as_os_str()], Duration::from_secs(30));
    let e = stderr(&o);
    assert!(!o.status.success());
    assert!(e.contains("'NaN' is not a number") && e.contains("column dy") && !e.contains("empty"), "{e}");
    std::fs::write(&csv, "dx,dy,dz\n70,,60\n71,72,61\n73,70,62\n75,76,65\n60,61,55\n").unwrap();
    let e = stderr(&run(&[os("fit-dz"), os("--csv"), csv.as_os_str()], Duration::from_secs(30)));
    assert!(e.contains("empty cell"), "{e}");
}

#[test]
fn fit_dz_refuses_a_model_of_nulls() {
    // Diameters in range but a fit whose solve overflows: dz values of 1e300 are out of range
    // too, so the library's own guard (non-finite coefficients) is tested in the unit tests; here
    // the binary must never write nulls: `inf` cells are refused naming the line.
    let dir = tmp("fit-inf");
    let csv = dir.join("i.csv");
    std::fs::write(&csv, "dx,dy,dz\n70,71,inf\n71,72,61\n73,70,62\n75,76,65\n60,61,55\n").unwrap();
    let out = dir.join("dz.json");
    let o = run(&[os("fit-dz"), os("--csv"), csv.as_os_str(), os("--out"), out.as_os_str()], Duration::from_secs(30));
    let e = stderr(&o);
    assert!(!o.status.success() && e.contains("line 2") && e.contains("column dz"), "{e}");
    assert!(!out.exists());
}

#[test]
fn detect_follows_no_symlink_loop_and_counts_each_image_once() {
    let dir = tmp("loop");
    let imgs = dir.join("imgs");
    std::fs::create_dir_all(imgs.join("a")).unwrap();
    orange_frame(&imgs.join("a/f.png"));
    std::os::unix::fs::symlink("..", imgs.join("a/loop")).unwrap();
    std::os::unix::fs::symlink(&imgs, imgs.join("self")).unwrap();
    let o = run(&[os("--json"), os("detect"), os("--images"), imgs.as_os_str()], Duration::from_secs(60));
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["images"].as_array().unwrap().len(), 1, "{v}");
}

#[test]
fn a_bad_file_is_reported_and_the_folder_goes_on() {
    let dir = tmp("badfile");
    let imgs = dir.join("imgs");
    std::fs::create_dir_all(&imgs).unwrap();
    orange_frame(&imgs.join("a_good.png"));
    orange_frame(&imgs.join("c_good.png"));
    // A truncated PNG, a dangling symlink and a BMP (which must decode).
    let png = std::fs::read(imgs.join("a_good.png")).unwrap();
    std::fs::write(imgs.join("b_cut.png"), &png[..png.len() / 2]).unwrap();
    std::os::unix::fs::symlink(dir.join("nowhere.jpg"), imgs.join("d_dangling.jpg")).unwrap();
    image::open(imgs.join("a_good.png")).unwrap().save(imgs.join("e.bmp")).unwrap();
    let o = run(&[os("--json"), os("detect"), os("--images"), imgs.as_os_str()], Duration::from_secs(60));
    let e = stderr(&o);
    assert!(!o.status.success(), "something failed: the exit code must say so");
    assert!(e.contains("b_cut.png") && e.contains("d_dangling.jpg"), "{e}");
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let done: Vec<&str> = v["images"].as_array().unwrap().iter().map(|i| i["image"].as_str().unwrap()).collect();
    assert_eq!(done.len(), 3, "{done:?}");
    assert!(done.iter().any(|p| p.ends_with("e.bmp")) && done.iter().any(|p| p.ends_with("c_good.png")), "{done:?}");
    assert_eq!(v["failed"].as_array().unwrap().len(), 2, "{v}");
}

#[test]
fn eval_detect_refuses_a_missing_labels_folder_or_a_file() {
    let dir = tmp("labels");
    let imgs = dir.join("imgs");
    std::fs::create_dir_all(&imgs).unwrap();
    orange_frame(&imgs.join("f.png"));
    let missing = dir.join("no_such_labels");
    let o = run(
        &[os("eval"), os("detect"), os("--images"), imgs.as_os_str(), os("--labels"), missing.as_os_str()],
        Duration::from_secs(60),
    );
    assert!(!o.status.success() && stderr(&o).contains("no_such_labels"), "{}", stderr(&o));
    let file = dir.join("labels.txt");
    std::fs::write(&file, "0 0.5 0.5 0.1 0.1\n").unwrap();
    let o = run(
        &[os("eval"), os("detect"), os("--images"), imgs.as_os_str(), os("--labels"), file.as_os_str()],
        Duration::from_secs(60),
    );
    let e = stderr(&o);
    assert!(!o.status.success() && e.contains("labels.txt") && e.contains("not a folder"), "{e}");
}

#[test]
fn eval_detect_follows_no_symlink_loop() {
    let dir = tmp("evalloop");
    let imgs = dir.join("imgs");
    std::fs::create_dir_all(imgs.join("g")).unwrap();
    orange_frame(&imgs.join("g/f.png"));
    std::os::unix::fs::symlink("..", imgs.join("g/up")).unwrap();
    let o = run(&[os("--json"), os("eval"), os("detect"), os("--images"), imgs.as_os_str()], Duration::from_secs(60));
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["total"]["images"], 1, "{v}");
}

#[test]
fn tile_bounds_are_checked_before_any_work() {
    let dir = tmp("tile");
    let missing = dir.join("no_images_here");
    for (tile, want) in [("0", "--tile 0"), ("100", "--tile 100")] {
        // The images folder does not exist: the flag must be refused first, naming the flag.
        let o =
            run(&[os("detect"), os("--images"), missing.as_os_str(), os("--tile"), os(tile)], Duration::from_secs(30));
        let e = stderr(&o);
        assert!(!o.status.success() && e.contains(want) && e.contains("1..=8"), "{e}");
    }
}

#[test]
fn a_camera_file_that_is_a_symlink_to_dev_zero_fails_quickly() {
    let dir = tmp("zero");
    let cam = dir.join("camera.json");
    std::os::unix::fs::symlink("/dev/zero", &cam).unwrap();
    let t0 = Instant::now();
    let e = citrus_loc::camera::CameraIntrinsics::load(&cam, None).unwrap_err().to_string();
    assert!(t0.elapsed() < Duration::from_secs(5));
    assert!(e.contains("camera.json") && e.contains("not a regular file"), "{e}");
}

#[test]
fn a_boxes_file_that_is_a_fifo_or_dev_zero_is_refused() {
    let dir = tmp("fifo");
    let img = dir.join("f.png");
    orange_frame(&img);
    let fifo = dir.join("boxes.json");
    assert!(Command::new("mkfifo").arg(&fifo).status().unwrap().success());
    let o = run(
        &[
            os("segment"),
            os("--rgb"),
            img.as_os_str(),
            os("--boxes"),
            fifo.as_os_str(),
            os("--out"),
            dir.join("o").as_os_str(),
        ],
        Duration::from_secs(30),
    );
    let e = stderr(&o);
    assert!(!o.status.success() && e.contains("boxes.json") && e.contains("FIFO"), "{e}");
    let zero = dir.join("zero.json");
    std::os::unix::fs::symlink("/dev/zero", &zero).unwrap();
    let o = run(
        &[
            os("segment"),
            os("--rgb"),
            img.as_os_str(),
            os("--boxes"),
            zero.as_os_str(),
            os("--out"),
            dir.join("o").as_os_str(),
        ],
        Duration::from_secs(30),
    );
    assert!(!o.status.success() && stderr(&o).contains("zero.json"), "{}", stderr(&o));
}

#[test]
fn a_camera_with_fx_1e_minus_30_is_refused_at_load() {
    let dir = tmp("fx");
    let cam = dir.join("cam.json");
    std::fs::write(&cam, r#"{"fx_px":1e-30,"fy_px":1e-30,"cx_px":80,"cy_px":60,"width":160,"height":120}"#).unwrap();
    let e = citrus_loc::camera::CameraIntrinsics::load(&cam, None).unwrap_err().to_string();
    assert!(e.contains("cam.json") && e.contains("fx = ") && e.contains("outside [1, 100000]"), "{e}");
}

#[test]
fn a_bogus_wgpu_backend_is_an_error_naming_the_variable() {
    let dir = tmp("wgpu");
    let o = bin()
        .env("WGPU_BACKEND", "bogus")
        .args(["segment", "--backend", "gpu", "--out"])
        .arg(dir.join("o"))
        .output()
        .unwrap();
    let e = stderr(&o);
    assert!(!o.status.success() && e.contains("WGPU_BACKEND=bogus") && e.contains("vulkan"), "{e}");
}

#[test]
fn no_adapter_is_said_once() {
    let dir = tmp("noadapter");
    let o = bin()
        .env("WGPU_ADAPTER_NAME", "no-such-adapter-anywhere")
        .args(["segment", "--backend", "gpu", "--out"])
        .arg(dir.join("o"))
        .output()
        .unwrap();
    let e = stderr(&o);
    assert!(!o.status.success());
    assert_eq!(e.matches("no GPU adapter").count(), 1, "{e}");
}
