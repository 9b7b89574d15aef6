//! Finding the images under a folder for `detect` and `eval detect`: each real folder is visited
//! once (a symlink loop or a second link to a folder adds nothing), and what cannot be listed is
//! reported instead of ending the walk.

use citrus_loc::error::{Error, Result};
use std::collections::HashSet;
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};

/// The extensions taken for images (lower case); every one of them decodes.
pub const IMAGE_EXTS: [&str; 6] = ["jpg", "jpeg", "png", "tif", "tiff", "bmp"];

/// What a walk found.
#[derive(Debug, Default)]
pub struct ImageList {
    /// The images, sorted, as (path, path relative to the root).
    pub images: Vec<(PathBuf, PathBuf)>,
    /// Entries that could not be listed or followed (a dangling symlink, an unreadable folder),
    /// with why; the caller reports them and counts them as failures.
    pub problems: Vec<(PathBuf, String)>,
}

fn has_image_ext(p: &Path) -> bool {
    p.extension().and_then(|x| x.to_str()).is_some_and(|x| IMAGE_EXTS.contains(&x.to_ascii_lowercase().as_str()))
}

/// The images under `root` (or `root` itself when it is a file). Symlinks are followed, but each
/// real folder (device and inode) is entered once. An error only when `root` itself is unreadable
/// or nothing at all is found.
pub fn list_images(root: &Path) -> Result<ImageList> {
    let meta = std::fs::metadata(root).map_err(|e| Error::io(root, e))?;
    if !meta.is_dir() {
        let rel = PathBuf::from(root.file_name().unwrap_or_default());
        return Ok(ImageList { images: vec![(root.to_path_buf(), rel)], problems: Vec::new() });
    }
    let mut list = ImageList::default();
    let mut seen: HashSet<(u64, u64)> = HashSet::new();
    seen.insert((meta.dev(), meta.ino()));
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        let entries = match std::fs::read_dir(&dir) {
            Ok(rd) => rd,
            Err(e) => {
                list.problems.push((dir.clone(), format!("cannot list the folder: {e}")));
                continue;
            }
        };
        for e in entries {
            let p = match e {
                Ok(e) => e.path(),
                Err(e) => {
                    list.problems.push((dir.clone(), format!("cannot list the folder: {e}")));
                    break;
                }
            };
            match std::fs::metadata(&p) {
                Ok(m) if m.is_dir() => {
                    if seen.insert((m.dev(), m.ino())) {
                        stack.push(p);
                    }
                }
                Ok(_) if has_image_ext(&p) => {
                    let rel = p.strip_prefix(root).unwrap_or(&p).to_path_buf();
                    list.images.push((p, rel));
                }
                Ok(_) => {}
                Err(e) if has_image_ext(&p) => list.problems.push((p, format!("cannot be opened: {e}"))),
                Err(_) => {}
            }
        }
    }
    list.images.sort();
    list.problems.sort_by(|a, b| a.0.cmp(&b.0));
    if list.images.is_empty() && list.problems.is_empty() {
        return Err(Error::file(root, format!("holds no image (.{})", IMAGE_EXTS.join(" ."))));
    }
    Ok(list)
}

impl ImageList {
    /// The list without images that share a name once the extension goes (`a.png` and `a.jpg`:
    /// both would write `a.json`, or read `a.txt`): each of them becomes a problem naming the
    /// others, so that it is reported and skipped (as `run` reports such files unpaired) and never
    /// overwrites another's output.
    pub fn unique_stems(mut self) -> ImageList {
        let mut by_stem: std::collections::BTreeMap<PathBuf, Vec<usize>> = Default::default();
        for (i, (_, rel)) in self.images.iter().enumerate() {
            by_stem.entry(rel.with_extension("")).or_default().push(i);
        }
        let mut drop = vec![false; self.images.len()];
        for (stem, idx) in by_stem.iter().filter(|(_, v)| v.len() > 1) {
            for &i in idx {
                drop[i] = true;
                let others: Vec<String> =
                    idx.iter().filter(|&&j| j != i).map(|&j| self.images[j].0.display().to_string()).collect();
                let why = format!(
                    "shares the name {} with {}: skipped (its outputs and labels would be the other's; rename one)",
                    stem.display(),
                    others.join(", ")
                );
                self.problems.push((self.images[i].0.clone(), why));
            }
        }
        let mut keep = drop.iter().map(|d| !d);
        self.images.retain(|_| keep.next().unwrap_or(true));
        self.problems.sort_by(|a, b| a.0.cmp(&b.0));
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_symlink_loop_is_walked_once() {
        let d = tempfile::tempdir().unwrap();
        let sub = d.path().join("a");
        std::fs::create_dir(&sub).unwrap();
        std::fs::write(sub.join("x.png"), b"").unwrap();
        std::os::unix::fs::symlink("..", sub.join("up")).unwrap();
        std::os::unix::fs::symlink(d.path().join("missing.jpg"), d.path().join("dangling.jpg")).unwrap();
        let l = list_images(d.path()).unwrap();
        assert_eq!(l.images.len(), 1, "{:?}", l.images);
        assert_eq!(l.problems.len(), 1, "{:?}", l.problems);
        assert!(l.problems[0].0.ends_with("dangling.jpg"));
    }

    #[test]
    fn images_of_one_stem_are_both_problems() {
        let d = tempfile::tempdir().unwrap();
        for n in ["a.png", "a.jpg", "b.png"] {
            std::fs::write(d.path().join(n), b"").unwrap();
        }
        let l = list_images(d.path()).unwrap().unique_stems();
        assert_eq!(l.images.len(), 1, "{:?}", l.images);
        assert!(l.images[0].0.ends_with("b.png"));
        assert_eq!(l.problems.len(), 2, "{:?}", l.problems);
        assert!(l.problems[0].1.contains("a.png") && l.problems[1].1.contains("a.jpg"), "{:?}", l.problems);
    }
}
