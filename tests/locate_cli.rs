//! `citrus-loc fit-dz` and `citrus-loc eval locate` end to end, through the real binary.

use citrus_loc::locate::DzModel;
use citrus_loc::synth::{SceneConfig, generate};
use rand::{Rng, SeedableRng};
use std::path::PathBuf;
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_citrus-loc"))
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("citrus-loc-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn fit_dz_recovers_the_paper_model_from_noisy_measurements() {
    let dir = tmp("fit");
    let truth = DzModel::default();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let mut csv = String::from("# measured fruit\ndx,dy,dz\n");
    let mut noise2 = 0.0;
    for _ in 0..137 {
        let dx: f64 = rng.gen_range(50.0..90.0);
        let dy: f64 = dx * rng.gen_range(0.9..1.1);
        let e: f64 = rng.gen_range(-1.0..1.0) * 4.0;
        noise2 += e * e;
        csv.push_str(&format!("{dx:.3},{dy:.3},{:.3}\n", truth.dz_mm(dx, dy) + e));
    }
    let csv_path = dir.join("m.csv");
    std::fs::write(&csv_path, csv).unwrap();
    let out = dir.join("dz.json");
    let o = bin().args(["fit-dz", "--csv"]).arg(&csv_path).arg("--out").arg(&out).output().unwrap();
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{text} {}", String::from_utf8_lossy(&o.stderr));
    assert!(text.contains("RMSE") && text.contains("R^2"), "{text}");
    let m = DzModel::load(&out).unwrap();
    assert_eq!(m.n, Some(137));
    // The least-squares RMSE is at most the noise's own RMS (the true β is one candidate).
    let noise_rms = (noise2 / 137.0f64).sqrt();
    assert!(m.rmse_mm.unwrap() <= noise_rms + 1e-9 && m.rmse_mm.unwrap() > 0.5 * noise_rms, "{m:?} {noise_rms}");
    assert!(m.r2.unwrap() > 0.8 && m.r2.unwrap() < 1.0, "{m:?}");
    // The fitted model predicts like the paper's over the measured range.
    for (dx, dy) in [(55.0, 56.0), (70.0, 68.0), (85.0, 88.0)] {
        assert!((m.dz_mm(dx, dy) - truth.dz_mm(dx, dy)).abs() < 2.0, "{dx} {dy}: {m:?}");
    }
    // --json prints the same model.
    let o = bin().args(["--json", "fit-dz", "--csv"]).arg(&csv_path).output().unwrap();
    let j: DzModel = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(j, m);
}

#[test]
fn fit_dz_bad_input_names_the_file_and_line() {
    let dir = tmp("fitbad");
    let cases = [
        ("nocol.csv", "dx,dy\n1,2\n", "no column dz"),
        ("badnum.csv", "dx,dy,dz\n60,61,60\n60,x,60\n", "line 3"),
        ("few.csv", "dx,dy,dz\n60,61,60\n70,71,69\n", "at least 5"),
        ("ragged.csv", "dx,dy,dz\n60,61\n", "2 cells"),
        ("empty.csv", "", "empty CSV"),
    ];
    for (name, text, needle) in cases {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        let o = bin().args(["fit-dz", "--csv"]).arg(&p).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{name}");
        assert!(err.contains(name) && err.contains(needle), "{name}: {err}");
    }
    let o = bin().args(["fit-dz", "--csv", "/nonexistent/m.csv"]).output().unwrap();
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("/nonexistent/m.csv"));
}

#[test]
fn eval_locate_against_synthetic_truth() {
    let dir = tmp("eval");
    let s = generate(&SceneConfig { seed: 4, n_fruit: 5, ..Default::default() }).unwrap();
    let paths = s.write_to_dir(&dir.join("scene"), "frame0").unwrap();
    // Results: every fruit found with its box shifted by 2 px, d +3 mm, dx -1, dy +2; dz missing for one.
    let mut res = String::from("frame,x0,y0,x1,y1,distance_mm,dx_mm,dy_mm,dz_mm\n");
    for (i, f) in s.fruits.iter().enumerate() {
        let [bx0, by0, bx1, by1] = f.box_px.edges();
        let dz = if i == 0 { String::new() } else { format!("{}", f.diameters_mm[2] - 4.0) };
        res.push_str(&format!(
            "frame0,{},{},{},{},{},{},{},{dz}\n",
            bx0 + 2.0,
            by0,
            bx1 + 2.0,
            by1,
            f.distance_mm + 3.0,
            f.diameters_mm[0] - 1.0,
            f.diameters_mm[1] + 2.0
        ));
    }
    // A false positive in another frame pairs with nothing.
    res.push_str("frame9,0,0,10,10,100,50,50,50\n");
    let rdir = dir.join("results");
    std::fs::create_dir_all(&rdir).unwrap();
    std::fs::write(rdir.join("fruit.csv"), res).unwrap();
    let o = bin()
        .args(["--json", "eval", "locate", "--results"])
        .arg(&rdir)
        .arg("--truth")
        .arg(&paths.truth)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["n_truth"], 5);
    assert_eq!(v["n_matched"], 5);
    let mae: Vec<f64> = v["mae_mm"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
    for (got, want) in mae.iter().zip([3.0, 1.0, 2.0, 4.0]) {
        assert!((got - want).abs() < 1e-3, "{mae:?}");
    }
    assert_eq!(v["n_values"][3], 4);
    assert!((v["bias_mm"][1].as_f64().unwrap() + 1.0).abs() < 1e-3);
    // Human-readable form quotes the paper's figures; a truth folder works as well as a file.
    let o = bin()
        .args(["eval", "locate", "--results"])
        .arg(&rdir)
        .arg("--truth")
        .arg(paths.truth.parent().unwrap())
        .output()
        .unwrap();
    let t = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success() && t.contains("3.98") && t.contains("5 paired"), "{t}");
    // A results folder without CSV is an error naming it.
    let empty = dir.join("none");
    std::fs::create_dir_all(&empty).unwrap();
    let o = bin().args(["eval", "locate", "--results"]).arg(&empty).arg("--truth").arg(&paths.truth).output().unwrap();
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("no .csv"));
}
