// Prelude `prep_summary`: what the restoration prep (restore_prep) writes per box and the kNN
// search (knn) reads, declared here once.
// Rust mirror: `PrepSummary` in src/restore/prep_gpu.rs (checked by its and knn_gpu's layout tests).

struct PrepSummary {
    n_points: u32, n_targets: u32, n_observed: u32, n_region: u32,
    n_valid: u32, n_outlier: u32, median: f32, centre: f32,
    x0: u32, y0: u32, x1: u32, y1: u32,
    pad0: u32, pad1: u32, pad2: u32, pad3: u32,
}
