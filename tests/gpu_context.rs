//! The process-wide GPU context: a lost device is replaced on the next call (a segmenter made
//! before the loss goes on, on the new device), and an application's own device can be installed.
//! One test, since both change the process-wide context.

#![cfg(feature = "gpu")]

mod common;

use citrus_loc::Backend;
use citrus_loc::gpu::GpuContext;
use citrus_loc::segment::{BoxItem, PixelBox, SegmentParams, Segmenter};
use image::RgbImage;

fn disc() -> (RgbImage, Vec<BoxItem>) {
    let frame = RgbImage::from_fn(96, 64, |x, y| {
        let (dx, dy) = (x as i32 - 40, y as i32 - 30);
        if dx * dx + dy * dy <= 225 { image::Rgb([240, 130, 20]) } else { image::Rgb([40, 120, 40]) }
    });
    (frame, vec![BoxItem { frame: 0, bbox: PixelBox { x: 22.0, y: 12.0, w: 36.0, h: 36.0 } }])
}

#[test]
fn a_lost_device_is_reopened_and_an_application_device_is_used() {
    let test = "a_lost_device_is_reopened_and_an_application_device_is_used";
    if !common::gpu_available(test) {
        return;
    }
    let (frame, boxes) = disc();
    let params = SegmentParams::default();
    let want = Segmenter::new(Backend::Cpu).unwrap().run(&[&frame], &boxes, &params).unwrap();
    let area = |s: &Segmenter| s.run(&[&frame], &boxes, &params).expect("GPU run").boxes[0].clone();

    let first = GpuContext::shared().expect("shared context");
    let seg = Segmenter::new(Backend::Gpu).unwrap();
    assert_eq!(area(&seg), want.boxes[0]);

    // Lose the device.
    first.device.destroy();
    let _ = first.device.poll(wgpu::PollType::wait_indefinitely());
    assert!(first.is_lost(), "{test}: destroy() did not report the device lost");
    // The segmenter made before the loss runs on a new device, with the same result.
    assert_eq!(area(&seg), want.boxes[0]);
    let second = GpuContext::shared().expect("reopened");
    assert!(!std::ptr::eq(first, second) && !second.is_lost(), "{test}: the lost context was not replaced");

    // An application's own device, installed: the stages run on it.
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor {
        backends: wgpu::Backends::PRIMARY,
        ..wgpu::InstanceDescriptor::new_without_display_handle()
    });
    let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions::default()))
        .expect("an adapter (the shared context found one)");
    let (device, queue) =
        pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor::default())).expect("device");
    let own = GpuContext::install(GpuContext::from_device(device, queue));
    assert!(std::ptr::eq(GpuContext::shared().unwrap(), own));
    assert_eq!(own.adapter_info().name, adapter.get_info().name);
    let seg = Segmenter::new(Backend::Gpu).unwrap();
    assert_eq!(seg.backend().adapter, own.adapter_name());
    let before = own.counters();
    assert_eq!(area(&seg), want.boxes[0]);
    let moved = own.counters().since(&before);
    // Submission 1 (M and histograms) reads 256 bins; submission 2 reads the crop back compact: M as
    // bytes, I_O and I_C as bits (under a u32 per pixel), and the hull.
    assert_eq!(moved.submissions, 2, "{test}: {moved:?}");
    let (up, down) = (moved.upload_bytes, moved.download_bytes);
    assert!(up >= 36 * 36 * 4 && (1024 + 36 * 36..1024 + 36 * 36 * 4).contains(&down), "{test}: {moved:?}");
    println!("{test}: reopened on {}, then ran on the application's {}", second.adapter_name(), own.adapter_name());
}
