//! Fruit-region extraction inside each detector box: the Cr-Cb map, Otsu, morphology, hole fill, main
//! region (I_O) and convex hull (I_C). Each stage has a WGSL shader and a CPU mirror of the same name.

pub mod crcb;
pub mod otsu;
