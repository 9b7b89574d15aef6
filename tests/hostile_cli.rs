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

// ---- Issue 22: names, messages, files and formats. ----

/// A 160x120 orange-disk frame `rgb.png`, a depth PNG of 800 mm and a camera (fx 800 px: the
/// 60 px disk is 60 mm wide at 0.8 m) in `dir`.
fn small_pair(dir: &Path) -> (PathBuf, PathBuf, PathBuf) {
    let (rgb, depth, cam) = (dir.join("rgb.png"), dir.join("depth.png"), dir.join("camera.json"));
    orange_frame(&rgb);
    citrus_loc::restore::depth_io::write_png_u16(&depth, 160, 120, vec![800; 160 * 120]).unwrap();
    std::fs::write(&cam, r#"{"fx": 800, "fy": 800, "cx": 80, "cy": 60, "width": 160, "height": 120}"#).unwrap();
    (rgb, depth, cam)
}

fn run_pair(rgb: &Path, depth: &Path, cam: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut args = vec![os("run"), os("--backend"), os("cpu"), os("--overlays"), os("none")];
    args.extend([os("--rgb"), rgb.as_os_str(), os("--depth"), depth.as_os_str(), os("--camera"), cam.as_os_str()]);
    args.extend([os("--out"), out.as_os_str()]);
    args.extend(extra.iter().map(os));
    run(&args, Duration::from_secs(120))
}

#[test]
fn detect_out_skips_both_images_of_one_stem() {
    let dir = tmp("stems");
    let (imgs, out) = (dir.join("imgs"), dir.join("out"));
    std::fs::create_dir_all(&imgs).unwrap();
    orange_frame(&imgs.join("a.png"));
    orange_frame(&imgs.join("a.jpg"));
    orange_frame(&imgs.join("b.png"));
    let o =
        run(&[os("detect"), os("--images"), imgs.as_os_str(), os("--out"), out.as_os_str()], Duration::from_secs(60));
    let e = stderr(&o);
    assert!(!o.status.success(), "{e}");
    assert!(e.contains("a.png") && e.contains("a.jpg") && e.contains("shares the name"), "{e}");
    assert!(!out.join("a.json").exists() && out.join("b.json").exists());
    // eval detect: both would read a.txt.
    std::fs::write(imgs.join("a.txt"), "0 0.5 0.5 0.4 0.5\n").unwrap();
    let o = run(&[os("eval"), os("detect"), os("--images"), imgs.as_os_str()], Duration::from_secs(60));
    assert!(!o.status.success() && stderr(&o).contains("shares the name"), "{}", stderr(&o));
}

#[test]
fn camera_json_errors_name_the_field_and_a_bom_is_accepted() {
    let dir = tmp("camjson");
    let (rgb, depth, cam) = small_pair(&dir);
    let cases = [
        (
            r#"{"fx": "800", "fy": 800, "cx": 80, "cy": 60, "width": 160, "height": 120}"#,
            "fx_px (or fx): expected a number (pixels), got the string \"800\"",
        ),
        (
            r#"{"fx": 800, "fy": 800, "cx": 80, "cy": 60, "width": 160.5, "height": 120}"#,
            "width (or image_width): expected a whole number of pixels, got 160.5",
        ),
        ("[800, 800, 80, 60]", "expected a JSON object"),
        (r#"{"fx": 800, "cx": 80, "cy": 60, "width": 160, "height": 120}"#, "no field fy_px (or fy)"),
    ];
    for (text, want) in cases {
        let bad = dir.join("bad.json");
        std::fs::write(&bad, text).unwrap();
        let o = run_pair(&rgb, &depth, &bad, &dir.join("out-bad"), &[]);
        let e = stderr(&o);
        assert!(!o.status.success() && e.contains(want) && e.contains("bad.json"), "{want}: {e}");
    }
    let bom = dir.join("bom.json");
    let mut text = "\u{feff}".as_bytes().to_vec();
    text.extend(std::fs::read(&cam).unwrap());
    std::fs::write(&bom, text).unwrap();
    let o = run_pair(&rgb, &depth, &bom, &dir.join("out-bom"), &[]);
    assert!(o.status.success(), "{}", stderr(&o));
}

#[test]
fn negative_numbers_reach_the_flags_check() {
    let dir = tmp("negative");
    let (rgb, depth, cam) = small_pair(&dir);
    let out = dir.join("out");
    for (flag, want) in [("--k", "'--k <K>'"), ("--iou", "--iou -1")] {
        let o = run_pair(&rgb, &depth, &cam, &out, &[flag, "-1"]);
        let e = stderr(&o);
        assert!(!o.status.success() && e.contains(want) && !e.contains("unexpected argument"), "{flag}: {e}");
    }
    let bag = dir.join("none.mcap");
    let o = run(
        &[
            os("run"),
            os("--bag"),
            bag.as_os_str(),
            os("--rgb-topic"),
            os("/c"),
            os("--depth-topic"),
            os("/d"),
            os("--info-topic"),
            os("/i"),
            os("--sync-tol-ms"),
            os("-5"),
            os("--out"),
            out.as_os_str(),
        ],
        Duration::from_secs(30),
    );
    assert!(!o.status.success() && stderr(&o).contains("--sync-tol-ms"), "{}", stderr(&o));
    let o = run(&[os("segment"), os("--out"), out.as_os_str(), os("--margin"), os("-1")], Duration::from_secs(30));
    assert!(!o.status.success() && stderr(&o).contains("--margin -1"), "{}", stderr(&o));
}

#[test]
fn stats_and_the_camera_size_are_checked_before_any_work() {
    let dir = tmp("before");
    let (rgb, depth, cam) = small_pair(&dir);
    let out = dir.join("out");
    let o = run_pair(&rgb, &depth, &cam, &out, &["--stats", dir.to_str().unwrap()]);
    assert!(!o.status.success() && stderr(&o).contains("--stats") && stderr(&o).contains("is a folder"));
    assert!(!out.join("rgb.json").exists(), "no work may be done");
    // Folders of frames with a camera of another size: one error, before any frame.
    let (rgbs, depths) = (dir.join("rgbs"), dir.join("depths"));
    std::fs::create_dir_all(&rgbs).unwrap();
    std::fs::create_dir_all(&depths).unwrap();
    for i in 0..4 {
        std::fs::copy(&rgb, rgbs.join(format!("f{i}.png"))).unwrap();
        std::fs::copy(&depth, depths.join(format!("f{i}.png"))).unwrap();
    }
    let big = dir.join("big.json");
    std::fs::write(&big, r#"{"fx": 800, "fy": 800, "cx": 160, "cy": 120, "width": 320, "height": 240}"#).unwrap();
    let o = run_pair(&rgbs, &depths, &big, &dir.join("out2"), &[]);
    let e = stderr(&o);
    assert!(!o.status.success() && e.contains("--camera") && e.contains("before any work"), "{e}");
    assert_eq!(e.matches("320x240").count(), 1, "one error, not one per frame: {e}");
    assert!(!dir.join("out2").join("f0.json").exists());
}

#[test]
fn a_stem_with_a_comma_is_quoted_and_eval_locate_reads_it_back() {
    let dir = tmp("comma");
    let (rgb, depth, cam) = small_pair(&dir);
    let (rgbs, depths, out, truth) = (dir.join("rgbs"), dir.join("depths"), dir.join("out"), dir.join("truth"));
    for d in [&rgbs, &depths, &truth] {
        std::fs::create_dir_all(d).unwrap();
    }
    std::fs::copy(&rgb, rgbs.join("row 3, tree \"7\".png")).unwrap();
    std::fs::copy(&depth, depths.join("row 3, tree \"7\".png")).unwrap();
    let o = run_pair(&rgbs, &depths, &cam, &out, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let csv = std::fs::read_to_string(out.join("row 3, tree \"7\".csv")).unwrap();
    assert!(csv.lines().nth(1).unwrap().starts_with("\"row 3, tree \"\"7\"\"\",0,"), "{csv}");
    std::fs::write(truth.join("t.csv"), &csv).unwrap();
    let o = run(
        &[os("eval"), os("locate"), os("--results"), out.as_os_str(), os("--truth"), truth.as_os_str()],
        Duration::from_secs(30),
    );
    let text = String::from_utf8_lossy(&o.stdout);
    let n = csv.lines().count() - 1;
    assert!(n >= 1 && o.status.success(), "{text} {}", stderr(&o));
    assert!(text.contains(&format!("{n} measured fruit, {n} paired")), "{text}");
}

/// A PNG's bytes with an `eXIf` chunk (EXIF Orientation `orientation`) after its header.
fn with_exif_orientation(png: &[u8], orientation: u16) -> Vec<u8> {
    fn crc32(bytes: &[u8]) -> u32 {
        let mut c = 0xffff_ffffu32;
        for &b in bytes {
            c ^= b as u32;
            for _ in 0..8 {
                c = if c & 1 != 0 { 0xedb8_8320 ^ (c >> 1) } else { c >> 1 };
            }
        }
        !c
    }
    let mut exif = b"MM\0*\0\0\0\x08\0\x01\x01\x12\0\x03\0\0\0\x01".to_vec();
    exif.extend(orientation.to_be_bytes());
    exif.extend([0, 0, 0, 0, 0, 0]);
    let mut chunk = (exif.len() as u32).to_be_bytes().to_vec();
    let mut body = b"eXIf".to_vec();
    body.extend(&exif);
    chunk.extend(&body);
    chunk.extend(crc32(&body).to_be_bytes());
    let end_of_ihdr = 8 + 8 + 13 + 4;
    [&png[..end_of_ihdr], &chunk, &png[end_of_ihdr..]].concat()
}

#[test]
fn a_png_with_exif_orientation_is_rotated_as_a_jpeg_is() {
    let dir = tmp("orient");
    let p = dir.join("plain.png");
    orange_frame(&p);
    let rotated = dir.join("rot6.png");
    std::fs::write(&rotated, with_exif_orientation(&std::fs::read(&p).unwrap(), 6)).unwrap();
    let o = run(&[os("--json"), os("detect"), os("--images"), rotated.as_os_str()], Duration::from_secs(60));
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!((v["images"][0]["width"].as_u64(), v["images"][0]["height"].as_u64()), (Some(120), Some(160)), "{v}");
}

#[test]
fn no_vulkan_loader_errors_without_xdg_runtime_dir() {
    let out = tmp("xdg");
    let o =
        bin().env_remove("XDG_RUNTIME_DIR").args(["segment", "--backend", "auto", "--out"]).arg(&out).output().unwrap();
    let e = stderr(&o);
    assert!(o.status.success(), "{e}");
    assert!(!e.lines().any(|l| l.trim_start().starts_with("error:")), "{e}");
}
