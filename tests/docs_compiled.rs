//! Every page of docs/ (and the README) is compiled as a doctest through `src/lib.rs`: a page that is
//! missing from that list would let its Rust examples rot unseen.

use std::fs;

#[test]
fn every_doc_page_is_a_doctest() {
    let lib = fs::read_to_string("src/lib.rs").expect("src/lib.rs");
    assert!(lib.contains("\"../README.md\""), "README.md is not included as a doctest in src/lib.rs");
    let mut missing = Vec::new();
    for entry in fs::read_dir("docs").expect("docs/") {
        let path = entry.expect("docs entry").path();
        if path.extension().and_then(|e| e.to_str()) != Some("md") {
            continue;
        }
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or_default().to_string();
        if !lib.contains(&format!("\"../docs/{name}\"")) {
            missing.push(name);
        }
    }
    assert!(
        missing.is_empty(),
        "docs pages not compiled as doctests (add them to doc_pages! in src/lib.rs): {missing:?}"
    );
}

#[test]
fn no_untagged_code_fences() {
    // rustdoc takes an untagged fence for Rust: prose examples must say `text` (or their language).
    let mut pages = vec!["README.md".to_string()];
    for entry in fs::read_dir("docs").expect("docs/") {
        let p = entry.expect("docs entry").path();
        if p.extension().and_then(|e| e.to_str()) == Some("md") {
            pages.push(p.to_string_lossy().into_owned());
        }
    }
    let mut bad = Vec::new();
    for page in pages {
        let text = fs::read_to_string(&page).expect("page");
        let mut inside = false;
        for (i, line) in text.lines().enumerate() {
            let t = line.trim_start();
            if let Some(rest) = t.strip_prefix("```") {
                if !inside && rest.trim().is_empty() {
                    bad.push(format!("{page}:{}", i + 1));
                }
                inside = !inside;
            }
        }
    }
    assert!(bad.is_empty(), "untagged code fences (tag them `text` or their language): {bad:?}");
}
