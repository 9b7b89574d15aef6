//! Offline throughput of `citrus-loc run` on a folder of 24 synthetic 1920x1080 frames (8 fruit
//! each, 40% of their depth missing): for each configuration, from the same run, frames/s end to
//! end, the chain's own ms per frame (the mean of `times.total_ms` of the frame JSONs), the ratio of
//! wall time per frame to it, and each stage's busy share (from `--stats`).
//!
//! `cargo bench --bench throughput` (no criterion: each configuration is one run of the binary on
//! the folder, which is what a user sees). `THROUGHPUT_FRAMES=N` changes the number of frames,
//! `THROUGHPUT_CONFIGS=a,b` picks configurations by label.

use citrus_loc::restore::depth_io::write_png_u16;
use citrus_loc::synth::{SceneConfig, generate};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

fn frames_dir(n: usize) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("throughput_{n}"));
    let ready = dir.join("ready");
    if ready.exists() {
        return dir;
    }
    let (rgb, depth) = (dir.join("rgb"), dir.join("depth"));
    std::fs::create_dir_all(&rgb).expect("rgb dir");
    std::fs::create_dir_all(&depth).expect("depth dir");
    let mut cam = None;
    for i in 0..n {
        let s = generate(&SceneConfig { seed: 1 + i as u64, ..Default::default() }).expect("scene");
        s.rgb.save(rgb.join(format!("f{i:03}.png"))).expect("rgb png");
        write_png_u16(&depth.join(format!("f{i:03}.png")), s.rgb.width(), s.rgb.height(), s.depth_u16())
            .expect("depth png");
        cam = Some(s.camera);
    }
    cam.expect("one frame").save_json(&dir.join("camera.json")).expect("camera");
    std::fs::write(&ready, b"").expect("ready");
    dir
}

struct Row {
    label: String,
    fps: f64,
    chain_ms: f64,
    ratio: f64,
    cpu_ms: Option<f64>,
    shares: String,
}

/// CPU time (user + system) of the waited-for children of this process, s (Linux; None elsewhere).
fn children_cpu_s() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the command name: state is field 3; cutime and cstime are fields 16 and 17.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = f.get(13)?.parse::<f64>().ok()? + f.get(14)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

fn run(dir: &Path, n: usize, label: &str, extra: &[String]) -> Option<Row> {
    let out = dir.join(format!("out_{label}"));
    let _ = std::fs::remove_dir_all(&out);
    let stats = dir.join(format!("stats_{label}.json"));
    let cpu0 = children_cpu_s();
    let t0 = Instant::now();
    let o = Command::new(env!("CARGO_BIN_EXE_citrus-loc"))
        .args(["run", "--backend", "cpu", "--rgb"])
        .arg(dir.join("rgb"))
        .arg("--depth")
        .arg(dir.join("depth"))
        .arg("--camera")
        .arg(dir.join("camera.json"))
        .arg("--out")
        .arg(&out)
        .arg("--stats")
        .arg(&stats)
        .args(extra)
        .output()
        .expect("citrus-loc run");
    let wall = t0.elapsed().as_secs_f64();
    let cpu_ms = cpu0.zip(children_cpu_s()).map(|(a, b)| (b - a) * 1e3 / n as f64);
    if !o.status.success() {
        eprintln!("{label}: run failed: {}", String::from_utf8_lossy(&o.stderr));
        return None;
    }
    let mut chain = Vec::new();
    for i in 0..n {
        let j: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join(format!("f{i:03}.json"))).expect("frame json"))
                .expect("json");
        chain.push(j["times"]["total_ms"].as_f64().expect("total_ms"));
    }
    let chain_ms = chain.iter().sum::<f64>() / n as f64;
    let shares = std::fs::read(&stats)
        .ok()
        .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
        .map(|s| {
            let w = s["wall_s"].as_f64().unwrap_or(f64::NAN);
            s["stages"]
                .as_array()
                .map(|st| {
                    st.iter()
                        .map(|x| {
                            format!(
                                "{} {:.0}%",
                                x["name"].as_str().unwrap_or("?"),
                                100.0 * x["busy_s"].as_f64().unwrap_or(f64::NAN) / w
                            )
                        })
                        .collect::<Vec<_>>()
                        .join(", ")
                })
                .unwrap_or_default()
        })
        .unwrap_or_else(|| "-".into());
    let per_frame_ms = wall * 1e3 / n as f64;
    Some(Row { label: label.into(), fps: n as f64 / wall, chain_ms, ratio: per_frame_ms / chain_ms, cpu_ms, shares })
}

fn main() {
    // `cargo bench` passes `--bench`; nothing else to parse.
    let n: usize = std::env::var("THROUGHPUT_FRAMES").ok().and_then(|v| v.parse().ok()).unwrap_or(24);
    let dir = frames_dir(n);
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/models/yolox_nano.onnx");
    let s = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>();
    let mut configs: Vec<(String, Vec<String>)> = vec![
        ("colour_none".into(), s(&["--overlays", "none"])),
        ("colour_all".into(), s(&["--overlays", "all"])),
        ("colour_none_sequential".into(), s(&["--overlays", "none", "--pipeline", "off"])),
        ("colour_all_sequential".into(), s(&["--overlays", "all", "--pipeline", "off"])),
    ];
    if model.exists() {
        let m = model.display().to_string();
        configs.push(("onnx_none".into(), s(&["--overlays", "none", "--model", &m])));
        configs.push(("onnx_all".into(), s(&["--overlays", "all", "--model", &m])));
    } else {
        println!("SKIP onnx configurations: {} is missing", model.display());
    }
    if let Ok(pick) = std::env::var("THROUGHPUT_CONFIGS") {
        let pick: Vec<&str> = pick.split(',').collect();
        configs.retain(|(l, _)| pick.contains(&l.as_str()));
    }
    println!("{n} synthetic 1920x1080 frames in {}", dir.display());
    let cores = std::thread::available_parallelism().map(|c| c.get()).unwrap_or(1);
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!("{cores} cores; load average before: {}", load.split_whitespace().take(3).collect::<Vec<_>>().join(" "));
    println!(
        "| configuration | frames/s | wall ms/frame | chain ms/frame | wall/chain | CPU ms/frame | busy share of the wall time |"
    );
    println!("|---|---|---|---|---|---|---|");
    for (label, extra) in &configs {
        if let Some(r) = run(&dir, n, label, extra) {
            let cpu = r.cpu_ms.map(|c| format!("{c:.0}")).unwrap_or_else(|| "-".into());
            println!(
                "| {} | {:.2} | {:.1} | {:.1} | {:.2} | {cpu} | {} |",
                r.label,
                r.fps,
                1e3 / r.fps,
                r.chain_ms,
                r.ratio,
                r.shares
            );
        }
    }
}
