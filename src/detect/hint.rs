//! Why an image may have given no fruit, read from its channels: a grey image (R = G = B), or
//! one in BGR order (OpenCV's `imread`), where orange fruit turn azure.

use crate::RgbRef;

/// Most pixels looked at (a regular sample of the image).
const SAMPLES: usize = 200_000;

/// The likely cause, as a sentence, where the channels give one; `None` otherwise. Meant for an
/// image on which a detector found nothing.
///
/// ```
/// let grey = image::RgbImage::from_pixel(64, 48, image::Rgb([90, 90, 90]));
/// let h = citrus_loc::detect::no_fruit_hint((&grey).into()).unwrap();
/// assert!(h.contains("grey"), "{h}");
/// ```
pub fn no_fruit_hint(img: RgbRef) -> Option<String> {
    let data = img.as_raw();
    let n = data.len() / 3;
    if n == 0 {
        return None;
    }
    let step = n.div_ceil(SAMPLES).max(1);
    let (mut seen, mut grey, mut orange, mut azure) = (0usize, 0usize, 0usize, 0usize);
    let mut i = 0;
    while i < n {
        let (r, g, b) = (i32::from(data[3 * i]), i32::from(data[3 * i + 1]), i32::from(data[3 * i + 2]));
        seen += 1;
        let spread = r.max(g).max(b) - r.min(g).min(b);
        if spread <= 3 {
            grey += 1;
        }
        // A saturated, bright orange; and the same with red and blue swapped.
        let strong = |hi: i32, lo: i32| hi >= 100 && hi - lo >= hi * 3 / 5;
        if r > g && g > b && strong(r, b) {
            orange += 1;
        } else if b > g && g > r && strong(b, r) {
            azure += 1;
        }
        i += step;
    }
    if grey * 100 >= seen * 98 {
        return Some(format!(
            "the image is grey (R = G = B in {:.0}% of pixels): the detectors need a colour image in RGB order",
            grey as f64 * 100.0 / seen as f64
        ));
    }
    if azure * 500 >= seen && azure >= 4 * orange.max(1) {
        return Some(format!(
            "the image looks like BGR ({:.1}% saturated azure pixels, where orange fruit would be, against {:.1}% \
             orange): give it in RGB order (OpenCV: cv2.cvtColor(img, cv2.COLOR_BGR2RGB))",
            azure as f64 * 100.0 / seen as f64,
            orange as f64 * 100.0 / seen as f64
        ));
    }
    None
}
