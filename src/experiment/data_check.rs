//! The data an experiment file names, as it reads now: each dataset's transition count and
//! fingerprint (per size cut of a `dataset.size` sweep), so that a report or `experiment
//! cells` can tell a finished cell made on other data from a current one, as `experiment
//! run` does. Without it only the file's settings are compared, and a cell trained on data
//! remade since would be counted.

use std::collections::HashMap;
use std::path::Path;

use super::{Cell, ExperimentFile, data_print, size_of};

/// The fingerprints of the data a file names, and the entries that could not be read.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DataCheck {
    /// (dataset entry, size cut) -> (transitions, fingerprint), as [`super::DatasetInputs`]
    /// stores them.
    prints: HashMap<(String, Option<usize>), (usize, String)>,
    /// Entries whose files could not be read, with the reason: their cells are judged by the
    /// file's settings alone.
    pub unread: Vec<(String, String)>,
}

impl DataCheck {
    /// Reads every dataset entry of `exp` that one of its cells trains on (paths relative to
    /// `base`), one at a time, and fingerprints it as the runner does. An entry that cannot be
    /// read is listed in [`DataCheck::unread`], not an error: a report of kept results must
    /// work on a machine without the data.
    pub fn read(exp: &ExperimentFile, base: &Path) -> Self {
        let cells = exp.cells();
        let mut check = Self::default();
        for d in &exp.datasets {
            let of_entry: Vec<&Cell> = cells.iter().filter(|c| c.dataset == d.name).collect();
            if of_entry.is_empty() {
                continue;
            }
            let ds = match exp.load_dataset(d, base) {
                Ok(ds) => ds,
                Err(e) => {
                    check.unread.push((d.name.clone(), e.to_string()));
                    continue;
                }
            };
            for c in of_entry {
                let size = match size_of(exp, c) {
                    Ok(s) => s,
                    Err(e) => {
                        check.unread.push((d.name.clone(), e.to_string()));
                        break;
                    }
                };
                let key = (d.name.clone(), size);
                if check.prints.contains_key(&key) {
                    continue;
                }
                let print = match size {
                    Some(n) => data_print(&ds.subsample(n, exp.data_seed)),
                    None => data_print(&ds),
                };
                check.prints.insert(key, print);
            }
        }
        check
    }

    /// The transitions and fingerprint of `cell`'s data as it reads now, as
    /// [`super::DatasetInputs`] stores them; None where the entry was not read.
    pub fn print_of(&self, exp: &ExperimentFile, cell: &Cell) -> Option<(usize, &str)> {
        let size = size_of(exp, cell).ok()?;
        self.prints
            .get(&(cell.dataset.clone(), size))
            .map(|(n, f)| (*n, f.as_str()))
    }
}
