//! Class names files (one name a line, like `coco.names`) and the class filter.

use crate::error::{Error, Result};
use std::path::Path;

/// Reads a names file: one class name a line, line i = class i; blank trailing lines are ignored,
/// surrounding white space trimmed.
pub fn read_names(path: &Path) -> Result<Vec<String>> {
    let text = crate::files::read_capped_string(path, crate::files::MAX_TEXT_BYTES, "names file")?;
    let mut names: Vec<String> = text.lines().map(|l| l.trim().to_string()).collect();
    while names.last().is_some_and(|n| n.is_empty()) {
        names.pop();
    }
    if names.is_empty() {
        return Err(Error::file(path, "names file holds no class name"));
    }
    Ok(names)
}

/// Which classes of the model are kept.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum ClassFilter {
    /// Every class.
    #[default]
    All,
    /// The classes of these names (needs a names file).
    Names(Vec<String>),
    /// The classes of these indices.
    Ids(Vec<usize>),
}

impl ClassFilter {
    /// Parses command-line values: each an index (`49`) or a name (`orange`); empty = all.
    pub fn parse(values: &[String]) -> Self {
        if values.is_empty() {
            return ClassFilter::All;
        }
        if let Ok(ids) = values.iter().map(|v| v.parse::<usize>()).collect::<std::result::Result<Vec<_>, _>>() {
            return ClassFilter::Ids(ids);
        }
        ClassFilter::Names(values.to_vec())
    }

    /// The class indices kept (`None` = all) for a model of `nc` classes and its names.
    pub fn resolve(&self, nc: usize, names: Option<(&Path, &[String])>) -> Result<Option<Vec<usize>>> {
        match self {
            ClassFilter::All => Ok(None),
            ClassFilter::Ids(ids) => {
                if let Some(&bad) = ids.iter().find(|&&i| i >= nc) {
                    return Err(Error::invalid(format!(
                        "class index {bad} is out of range: the model has {nc} classes"
                    )));
                }
                Ok(Some(ids.clone()))
            }
            ClassFilter::Names(want) => {
                let Some((path, names)) = names else {
                    return Err(Error::invalid(format!("class {:?} given by name needs a names file (--names)", want)));
                };
                want.iter()
                    .map(|w| {
                        names.iter().position(|n| n == w).ok_or_else(|| {
                            Error::file(path, format!("no class named {w:?} among its {} names", names.len()))
                        })
                    })
                    .collect::<Result<Vec<_>>>()
                    .map(Some)
            }
        }
    }
}
