//! Camera files in every supported format, and the errors for bad ones.

mod common;

use citrus_loc::camera::{CameraFormat, CameraIntrinsics, ZED2_FHD};
use std::path::PathBuf;

fn tmp(name: &str, text: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("citrus-loc-camera-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

const ZED_CONF: &str = "\
[LEFT_CAM_2K]
fx=1059.46
fy=1058.65
cx=1137.83
cy=629.625
k1=-0.0431

[LEFT_CAM_FHD]
fx=1059.46
fy=1058.65
cx=993.83
cy=548.625

[LEFT_CAM_HD]
fx=529.73
fy=529.325
cx=653.415
cy=364.8125

[LEFT_CAM_VGA]
fx=264.865
fy=264.6625
cx=343.2075
cy=191.90625

[RIGHT_CAM_HD]
fx=531.0
fy=531.0
cx=640.0
cy=360.0

[STEREO]
Baseline=119.9
";

#[test]
fn json_long_and_short_keys() {
    let c = ZED2_FHD;
    let p = tmp("ours.json", &serde_json::to_string(&c).unwrap());
    assert_eq!(CameraIntrinsics::load(&p, Some((1920, 1080))).unwrap(), c);
    let p = tmp("short.json", r#"{"width": 640, "height": 480, "fx": 625.5, "fy": 625.25, "cx": 329.0, "cy": 238.75}"#);
    let c = CameraIntrinsics::load(&p, None).unwrap();
    assert_eq!((c.fx_px, c.fy_px, c.cx_px, c.cy_px, c.width, c.height), (625.5, 625.25, 329.0, 238.75, 640, 480));
}

#[test]
fn save_json_round_trips() {
    let dir = std::env::temp_dir().join(format!("citrus-loc-camera-{}", std::process::id()));
    let p = dir.join("saved.json");
    ZED2_FHD.save_json(&p).unwrap();
    assert_eq!(CameraIntrinsics::load(&p, None).unwrap(), ZED2_FHD);
}

#[test]
fn real_realsense_json() {
    let Some(p) = common::shared_data("real_realsense_json", "depth/trunk_camera.json") else {
        return;
    };
    let c = CameraIntrinsics::load(&p, Some((640, 480))).unwrap();
    assert!((c.fx_px - 625.658325195).abs() < 1e-9 && (c.cy_px - 238.770706177).abs() < 1e-9);
    // The trunk depth map is 640x480: a 1280x720 frame is refused with the file named.
    let e = CameraIntrinsics::load(&p, Some((1280, 720))).unwrap_err().to_string();
    assert!(e.contains("trunk_camera.json") && e.contains("640x480"), "{e}");
}

#[test]
fn ros1_camera_info_message() {
    let y = "\
header:
  seq: 12
  stamp: {secs: 1, nsecs: 2}
  frame_id: \"zed_left_camera_optical_frame\"
height: 720
width: 1280
distortion_model: \"plumb_bob\"
D: [0.0, 0.0, 0.0, 0.0, 0.0]
K: [529.73, 0.0, 653.415, 0.0, 529.325, 364.8125, 0.0, 0.0, 1.0]
R: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
P: [529.73, 0.0, 653.415, 0.0, 0.0, 529.325, 364.8125, 0.0, 0.0, 0.0, 1.0, 0.0]
binning_x: 0
";
    let p = tmp("left.yaml", y);
    let c = CameraIntrinsics::load(&p, Some((1280, 720))).unwrap();
    assert_eq!((c.fx_px, c.fy_px, c.cx_px, c.cy_px), (529.73, 529.325, 653.415, 364.8125));
}

#[test]
fn ros2_lowercase_and_calibration_file_forms() {
    let y = "height: 480\nwidth: 640\nk:\n- 600.0\n- 0.0\n- 320.0\n- 0.0\n- 601.0\n- 240.0\n- 0.0\n- 0.0\n- 1.0\n";
    let c = CameraIntrinsics::load(&tmp("ros2.yml", y), None).unwrap();
    assert_eq!((c.fx_px, c.fy_px, c.cx_px, c.cy_px, c.width), (600.0, 601.0, 320.0, 240.0, 640));
    let y = "\
image_width: 1920
image_height: 1080
camera_name: zed2_left
camera_matrix:
  rows: 3
  cols: 3
  data: [1059.46, 0, 993.83,
         0, 1058.65, 548.625,
         0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0, 0, 0, 0, 0]
";
    let c = CameraIntrinsics::load(&tmp("calib.yaml", y), Some((1920, 1080))).unwrap();
    assert_eq!((c.fx_px, c.fy_px, c.cx_px, c.cy_px), (1059.46, 1058.65, 993.83, 548.625));
}

#[test]
fn zed_conf_section_by_resolution() {
    let p = tmp("SN12345.conf", ZED_CONF);
    let hd = CameraIntrinsics::load(&p, Some((1280, 720))).unwrap();
    assert_eq!((hd.fx_px, hd.cx_px, hd.cy_px), (529.73, 653.415, 364.8125));
    let fhd = CameraIntrinsics::load(&p, Some((1920, 1080))).unwrap();
    assert_eq!((fhd.fx_px, fhd.cx_px, fhd.width), (1059.46, 993.83, 1920));
    let k2 = CameraIntrinsics::load(&p, Some((2208, 1242))).unwrap();
    assert_eq!(k2.cx_px, 1137.83);
    let vga = CameraIntrinsics::load(&p, Some((672, 376))).unwrap();
    assert_eq!(vga.fy_px, 264.6625);
    // Not a ZED resolution, and no image size at all: errors naming the file.
    let e = CameraIntrinsics::load(&p, Some((640, 480))).unwrap_err().to_string();
    assert!(e.contains("SN12345.conf") && e.contains("640x480"), "{e}");
    assert!(CameraIntrinsics::load(&p, None).unwrap_err().to_string().contains("image size"));
    // A file without the needed section.
    let q = tmp("SN1.conf", "[LEFT_CAM_HD]\nfx=529\nfy=529\ncx=640\ncy=360\n");
    let e = CameraIntrinsics::load(&q, Some((1920, 1080))).unwrap_err().to_string();
    assert!(e.contains("LEFT_CAM_FHD"), "{e}");
}

#[test]
fn format_guess_by_extension_and_content() {
    let p = PathBuf::from("cam");
    assert_eq!(CameraFormat::guess(&p, " {\"fx\": 1}"), CameraFormat::Json);
    assert_eq!(CameraFormat::guess(&p, "[LEFT_CAM_HD]\nfx=1"), CameraFormat::ZedConf);
    assert_eq!(CameraFormat::guess(&p, "K: [1]"), CameraFormat::RosYaml);
    assert_eq!(CameraFormat::guess(&PathBuf::from("a.YML"), "{"), CameraFormat::RosYaml);
}

#[test]
fn absurd_and_broken_files_are_errors_naming_the_file() {
    let cases = [
        ("nan.json", r#"{"width": 640, "height": 480, "fx": NaN, "fy": 1, "cx": 1, "cy": 1}"#, "nan.json"),
        ("neg.json", r#"{"width": 640, "height": 480, "fx": -5, "fy": 600, "cx": 320, "cy": 240}"#, "fx"),
        ("huge.json", r#"{"width": 640, "height": 480, "fx": 600, "fy": 1e6, "cx": 320, "cy": 240}"#, "fy"),
        ("pp.json", r#"{"width": 640, "height": 480, "fx": 600, "fy": 600, "cx": 700, "cy": 240}"#, "cx"),
        ("zero.json", r#"{"width": 0, "height": 480, "fx": 600, "fy": 600, "cx": 0, "cy": 240}"#, "empty"),
        ("missing.json", r#"{"width": 640, "fx": 600, "fy": 600, "cx": 320, "cy": 240}"#, "height"),
        ("skew.yaml", "width: 640\nheight: 480\nK: [600, 1, 320, 0, 600, 240, 0, 0, 1]\n", "not of the form"),
        ("short.yaml", "width: 640\nheight: 480\nK: [600, 0, 320]\n", "3 values"),
        ("nok.yaml", "width: 640\nheight: 480\n", "no camera matrix"),
        ("open.yaml", "width: 640\nK: [600, 0,\n", "closing"),
        ("badnum.conf", "[LEFT_CAM_HD]\nfx=abc\n", "not a number"),
        ("nofy.conf", "[LEFT_CAM_HD]\nfx=529\ncx=640\ncy=360\n", "no fy"),
    ];
    for (name, text, needle) in cases {
        let p = tmp(name, text);
        let size = if name.ends_with(".conf") { Some((1280, 720)) } else { None };
        let e = CameraIntrinsics::load(&p, size).unwrap_err().to_string();
        assert!(e.contains(name) && e.contains(needle), "{name}: {e}");
    }
    let e = CameraIntrinsics::load(&PathBuf::from("/nonexistent/cam.json"), None).unwrap_err().to_string();
    assert!(e.contains("/nonexistent/cam.json"), "{e}");
}
