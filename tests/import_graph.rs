//! No import circles in the crate: no module uses another that uses it back, directly or around a
//! loop. A module is a file of `src/`; an edge is a `crate::`, `super::` or `self::` path in its code
//! (comments aside) that names an item of another module. A parent's `mod`/`pub use` of its
//! children and a child's use of its ancestors are not circles, so edges between a module and its
//! ancestors or descendants are left out.

use std::collections::{BTreeMap, BTreeSet};
use std::fs;
use std::path::Path;

/// `src/a/b.rs` -> `a::b`, `src/a/mod.rs` -> `a`, `src/lib.rs` -> `` (the crate root).
fn module_of(rel: &Path) -> String {
    let mut parts: Vec<String> = rel.iter().map(|p| p.to_string_lossy().into_owned()).collect();
    let last = parts.pop().unwrap_or_default();
    let stem = last.trim_end_matches(".rs");
    if stem != "mod" && stem != "lib" && stem != "main" {
        parts.push(stem.to_string());
    }
    parts.join("::")
}

fn collect(dir: &Path, root: &Path, out: &mut BTreeMap<String, String>) {
    for entry in fs::read_dir(dir).expect("read src") {
        let path = entry.expect("entry").path();
        if path.is_dir() {
            collect(&path, root, out);
        } else if path.extension().and_then(|e| e.to_str()) == Some("rs") {
            let rel = path.strip_prefix(root).expect("under src");
            if rel == Path::new("main.rs") {
                continue; // the binary's root: a crate of its own
            }
            let text = fs::read_to_string(&path).expect("read file");
            out.insert(module_of(rel), text);
        }
    }
}

/// The text without `//` comments (doc links are not imports) and string literals.
fn code_of(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for line in text.lines() {
        let mut in_str = false;
        let mut prev = '\0';
        let chars: Vec<char> = line.chars().collect();
        let mut i = 0;
        while i < chars.len() {
            let c = chars[i];
            if !in_str && c == '/' && chars.get(i + 1) == Some(&'/') {
                break;
            }
            if !in_str && c == '\'' && chars.get(i + 1) == Some(&'"') && chars.get(i + 2) == Some(&'\'') {
                i += 3; // the char literal '"'
                continue;
            }
            if c == '"' && prev != '\\' {
                in_str = !in_str;
            } else if !in_str {
                out.push(c);
            }
            prev = if prev == '\\' && c == '\\' { '\0' } else { c };
            i += 1;
        }
        out.push('\n');
    }
    out
}

fn is_ident(c: char) -> bool {
    c.is_alphanumeric() || c == '_'
}

/// Every path the code names through `crate::`, `super::` or `self::`, with `use` groups
/// (`a::{b, c::d}`) expanded, as segment lists resolved from the crate root.
fn paths_in(module: &str, code: &str) -> Vec<Vec<String>> {
    let here: Vec<String> = if module.is_empty() { vec![] } else { module.split("::").map(String::from).collect() };
    let chars: Vec<char> = code.chars().collect();
    let mut out = Vec::new();
    let mut i = 0;
    while i < chars.len() {
        let starts_word = i == 0 || !(is_ident(chars[i - 1]) || chars[i - 1] == ':');
        if starts_word && is_ident(chars[i]) {
            let mut j = i;
            while j < chars.len() && is_ident(chars[j]) {
                j += 1;
            }
            let word: String = chars[i..j].iter().collect();
            if matches!(word.as_str(), "crate" | "super" | "self") && chars.get(j) == Some(&':') {
                let mut base = if word == "crate" { vec![] } else { here.clone() };
                let mut k = j;
                if word == "super" {
                    base.pop();
                }
                // further super:: segments
                loop {
                    let rest: String = chars[k..chars.len().min(k + 9)].iter().collect();
                    if rest.starts_with("::super::") {
                        base.pop();
                        k += 7;
                    } else {
                        break;
                    }
                }
                let (paths, end) = tree(&chars, k, base);
                out.extend(paths);
                i = end.max(j);
                continue;
            }
            i = j;
            continue;
        }
        i += 1;
    }
    out
}

/// Parses `::a::b`, `::a::{b, c::{d}}` starting at `k` (at the `::`), prefixing `base`.
fn tree(chars: &[char], mut k: usize, base: Vec<String>) -> (Vec<Vec<String>>, usize) {
    let mut path = base;
    let mut out = Vec::new();
    loop {
        let two: String = chars[k..chars.len().min(k + 2)].iter().collect();
        if two != "::" {
            out.push(path);
            return (out, k);
        }
        k += 2;
        while k < chars.len() && chars[k].is_whitespace() {
            k += 1;
        }
        if chars.get(k) == Some(&'{') {
            k += 1;
            loop {
                while k < chars.len() && (chars[k].is_whitespace() || chars[k] == ',') {
                    k += 1;
                }
                if k >= chars.len() || chars[k] == '}' {
                    return (out, k + 1);
                }
                let s = k;
                while k < chars.len() && is_ident(chars[k]) {
                    k += 1;
                }
                let mut item = path.clone();
                if k > s {
                    item.push(chars[s..k].iter().collect());
                }
                let (sub, end) = tree(chars, k, item);
                out.extend(sub);
                k = end.max(k);
                // skip `as name` and anything up to the next separator
                while k < chars.len() && chars[k] != ',' && chars[k] != '}' {
                    k += 1;
                }
            }
        }
        let s = k;
        while k < chars.len() && is_ident(chars[k]) {
            k += 1;
        }
        if k == s {
            out.push(path);
            return (out, k);
        }
        path.push(chars[s..k].iter().collect());
    }
}

/// The deepest module named by the front of `path`.
fn resolve(path: &[String], modules: &BTreeSet<String>) -> Option<String> {
    (1..=path.len()).rev().map(|n| path[..n].join("::")).find(|m| modules.contains(m))
}

fn related(a: &str, b: &str) -> bool {
    let under = |x: &str, y: &str| y.is_empty() || x == y || x.starts_with(&format!("{y}::"));
    under(a, b) || under(b, a)
}

fn graph() -> BTreeMap<String, BTreeSet<String>> {
    let mut files = BTreeMap::new();
    collect(Path::new("src"), Path::new("src"), &mut files);
    let modules: BTreeSet<String> = files.keys().cloned().collect();
    let mut edges: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for (module, text) in &files {
        let set = edges.entry(module.clone()).or_default();
        for p in paths_in(module, &code_of(text)) {
            if let Some(target) = resolve(&p, &modules)
                && !related(module, &target)
            {
                set.insert(target);
            }
        }
    }
    edges
}

/// Strongly connected components with more than one module (Tarjan).
fn circles(edges: &BTreeMap<String, BTreeSet<String>>) -> Vec<Vec<String>> {
    struct T<'a> {
        edges: &'a BTreeMap<String, BTreeSet<String>>,
        index: BTreeMap<&'a str, usize>,
        low: BTreeMap<&'a str, usize>,
        stack: Vec<&'a str>,
        on: BTreeSet<&'a str>,
        out: Vec<Vec<String>>,
    }
    fn visit<'a>(t: &mut T<'a>, v: &'a str) {
        let n = t.index.len();
        t.index.insert(v, n);
        t.low.insert(v, n);
        t.stack.push(v);
        t.on.insert(v);
        let targets: Vec<&'a str> = t.edges.get(v).map(|s| s.iter().map(|x| x.as_str()).collect()).unwrap_or_default();
        for w in targets {
            if !t.index.contains_key(w) {
                visit(t, w);
                let lw = t.low[w];
                let lv = t.low.get_mut(v).expect("low");
                *lv = (*lv).min(lw);
            } else if t.on.contains(w) {
                let iw = t.index[w];
                let lv = t.low.get_mut(v).expect("low");
                *lv = (*lv).min(iw);
            }
        }
        if t.low[v] == t.index[v] {
            let mut comp = Vec::new();
            while let Some(w) = t.stack.pop() {
                t.on.remove(w);
                comp.push(w.to_string());
                if w == v {
                    break;
                }
            }
            if comp.len() > 1 {
                comp.sort();
                t.out.push(comp);
            }
        }
    }
    let mut t =
        T { edges, index: BTreeMap::new(), low: BTreeMap::new(), stack: vec![], on: BTreeSet::new(), out: vec![] };
    for v in edges.keys() {
        if !t.index.contains_key(v.as_str()) {
            visit(&mut t, v);
        }
    }
    t.out
}

#[test]
fn parser_resolves_groups_and_super() {
    let code = code_of("use crate::{a::b, c::{d, e::f as g}};\nfn x() { super::h::i(); } // crate::z::w\n");
    let mut got: Vec<String> = paths_in("m::n", &code).into_iter().map(|p| p.join("::")).collect();
    got.sort();
    assert_eq!(got, vec!["a::b", "c::d", "c::e::f", "m::h::i"]);
}

#[test]
fn the_finder_sees_a_planted_circle() {
    let mut edges = BTreeMap::new();
    edges.insert("a".to_string(), BTreeSet::from(["b".to_string()]));
    edges.insert("b".to_string(), BTreeSet::from(["c".to_string()]));
    edges.insert("c".to_string(), BTreeSet::from(["a".to_string()]));
    edges.insert("d".to_string(), BTreeSet::from(["a".to_string()]));
    assert_eq!(circles(&edges), vec![vec!["a".to_string(), "b".to_string(), "c".to_string()]]);
}

#[test]
fn no_import_circles() {
    let edges = graph();
    let found = circles(&edges);
    let show: Vec<String> = found
        .iter()
        .map(|c| {
            let links: Vec<String> = c
                .iter()
                .flat_map(|a| edges[a].iter().filter(|b| c.contains(b)).map(move |b| format!("{a} -> {b}")))
                .collect();
            links.join(", ")
        })
        .collect();
    assert!(found.is_empty(), "import circles:\n{}", show.join("\n"));
}
