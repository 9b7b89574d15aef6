//! The CPU kriging path against PyKrige's stored answers (tests/data/pykrige_golden.json, written
//! by scripts/pykrige_golden.py): `OrdinaryKriging(..., variogram_parameters=fixed,
//! n_closest_points=k, backend="loop")` on the same points. Agreement to 1e-6 relative.

use citrus_loc::restore::kriging::{ESTIMATED, LocalOptions, krige_points};
use citrus_loc::restore::variogram::{ModelKind, Variogram};

fn kind(name: &str) -> ModelKind {
    ModelKind::ALL.into_iter().find(|k| k.name() == name).expect("model name")
}

fn floats(v: &serde_json::Value) -> Vec<f64> {
    v.as_array().expect("array").iter().map(|x| x.as_f64().expect("number")).collect()
}

#[test]
fn cpu_kriging_matches_pykrige() {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/pykrige_golden.json"))
        .expect("golden file");
    let doc: serde_json::Value = serde_json::from_str(&text).expect("json");
    let mut checked = 0;
    for set in doc["sets"].as_array().expect("sets") {
        let (x, y, z) = (floats(&set["x"]), floats(&set["y"]), floats(&set["z"]));
        for case in set["cases"].as_array().expect("cases") {
            let model = case["model"].as_str().expect("model");
            let v = Variogram::from_params(kind(model), &floats(&case["params"])).expect("params");
            let k = case["k"].as_u64().expect("k") as usize;
            let (qx, qy) = (floats(&case["qx"]), floats(&case["qy"]));
            let (wz, ws) = (floats(&case["z"]), floats(&case["sigmasq"]));
            let got = krige_points(&x, &y, &z, &qx, &qy, &v, &LocalOptions { k, radius_px: None }).expect("kriging");
            let mut worst = (0.0f64, 0.0f64);
            for (i, e) in got.iter().enumerate() {
                assert_eq!(e.flags, ESTIMATED, "{} {model} k={k} query {i}", set["name"]);
                let rz = (e.value - wz[i]).abs() / wz[i].abs();
                let rs = (e.variance - ws[i]).abs() / ws[i].abs().max(1e-12);
                worst = (worst.0.max(rz), worst.1.max(rs));
                assert!(rz <= 1e-6, "{} {model} k={k} query {i}: z {} vs PyKrige {}", set["name"], e.value, wz[i]);
                assert!(rs <= 1e-6, "{} {model} k={k} query {i}: var {} vs PyKrige {}", set["name"], e.variance, ws[i]);
                checked += 1;
            }
            println!(
                "{} {model} k={k}: {} points, worst rel diff z {:.2e} variance {:.2e}",
                set["name"],
                got.len(),
                worst.0,
                worst.1
            );
        }
    }
    assert!(checked > 1000, "only {checked} golden points");
}
