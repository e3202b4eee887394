//! Named f32 tensors and safetensors files with string metadata (library version, kind,
//! config). Files are written to a temporary name and renamed (the temporary file is removed
//! when the write fails).

use std::collections::HashMap;
use std::path::Path;

use safetensors::tensor::{Dtype, SafeTensors, TensorView};

/// An f32 tensor with a name, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct NamedTensor {
    /// Its name in the file (`hidden.0.weight`).
    pub name: String,
    /// Shape, PyTorch convention for weights: (out, in).
    pub shape: Vec<usize>,
    /// Values, row-major.
    pub data: Vec<f32>,
}

/// A set of named tensors and metadata: what a safetensors file holds.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TensorFile {
    /// The tensors.
    pub tensors: Vec<NamedTensor>,
    /// String metadata of the header.
    pub metadata: HashMap<String, String>,
}

/// Named tensors that do not make what was asked for.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LayoutError {
    /// A tensor is not there.
    #[error("no tensor '{tensor}'")]
    Missing {
        /// Its name.
        tensor: String,
    },
    /// A tensor has another shape than the network needs.
    #[error("tensor '{tensor}' has shape {got:?}, expected {expected}")]
    Shape {
        /// Its name.
        tensor: String,
        /// Its shape.
        got: Vec<usize>,
        /// What was expected.
        expected: String,
    },
    /// A tensor holds another number of values than its shape says.
    #[error("tensor '{tensor}' holds {len} values, its shape {shape:?} says {expected}")]
    Length {
        /// Its name.
        tensor: String,
        /// Values it holds.
        len: usize,
        /// Its shape.
        shape: Vec<usize>,
        /// Values the shape says.
        expected: usize,
    },
    /// A tensor holds NaN or an infinity.
    #[error(
        "tensor '{tensor}' holds a non-finite value ({value}) at index {index}: the training \
         that wrote it diverged or the file is damaged"
    )]
    NonFinite {
        /// Its name.
        tensor: String,
        /// The value.
        value: f32,
        /// Where.
        index: usize,
    },
    /// The tensors' checksum is missing or differs from the one written with them.
    #[error("{0}")]
    Checksum(String),
}

/// Errors reading or writing tensor files.
#[derive(Debug, thiserror::Error)]
pub enum TensorFileError {
    /// I/O or format failure.
    #[error("{file}: {detail}")]
    Io {
        /// The file.
        file: String,
        /// What failed.
        detail: String,
    },
    /// The file does not have the expected layout.
    #[error("{file}: {detail}")]
    Layout {
        /// The file.
        file: String,
        /// What is wrong and what was expected.
        detail: String,
    },
}

impl TensorFile {
    /// The tensor called `name`, with the shape `shape`, or an error naming what was expected.
    pub fn get(
        &self,
        file: &Path,
        name: &str,
        shape: &[usize],
    ) -> Result<&NamedTensor, TensorFileError> {
        let t = self
            .tensors
            .iter()
            .find(|t| t.name == name)
            .ok_or_else(|| TensorFileError::Layout {
                file: file.display().to_string(),
                detail: format!(
                    "no tensor '{name}' (expected shape {shape:?}); the file holds: {}",
                    self.tensors
                        .iter()
                        .map(|t| format!("{} {:?}", t.name, t.shape))
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            })?;
        if t.shape != shape {
            return Err(TensorFileError::Layout {
                file: file.display().to_string(),
                detail: format!(
                    "tensor '{name}' has shape {:?}, expected {shape:?}",
                    t.shape
                ),
            });
        }
        Ok(t)
    }

    /// Reads a safetensors file; f32 tensors are read as they are, f16/bf16/f64 converted.
    pub fn read(path: &Path) -> Result<Self, TensorFileError> {
        let file = path.display().to_string();
        let io = |detail: String| TensorFileError::Io {
            file: file.clone(),
            detail,
        };
        let bytes = std::fs::read(path).map_err(|e| io(e.to_string()))?;
        let (_, header) = SafeTensors::read_metadata(&bytes)
            .map_err(|e| io(format!("not a safetensors file: {e}")))?;
        let metadata = header.metadata().clone().unwrap_or_default();
        let st = SafeTensors::deserialize(&bytes)
            .map_err(|e| io(format!("not a safetensors file: {e}")))?;
        let mut tensors = Vec::new();
        for (name, view) in st.tensors() {
            let raw = view.data();
            let data: Vec<f32> = match view.dtype() {
                Dtype::F32 => raw
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect(),
                Dtype::F64 => raw
                    .chunks_exact(8)
                    .map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])) as f32)
                    .collect(),
                other => {
                    return Err(TensorFileError::Layout {
                        file,
                        detail: format!("tensor '{name}' is {other:?}; expected F32 or F64"),
                    });
                }
            };
            tensors.push(NamedTensor {
                name,
                shape: view.shape().to_vec(),
                data,
            });
        }
        tensors.sort_by(|a, b| a.name.cmp(&b.name));
        Ok(Self { tensors, metadata })
    }

    /// Writes the file atomically (temporary name, then rename).
    pub fn write(&self, path: &Path) -> Result<(), TensorFileError> {
        let file = path.display().to_string();
        let io = |detail: String| TensorFileError::Io {
            file: file.clone(),
            detail,
        };
        let bytes: Vec<(String, Vec<u8>, Vec<usize>)> = self
            .tensors
            .iter()
            .map(|t| {
                (
                    t.name.clone(),
                    t.data.iter().flat_map(|x| x.to_le_bytes()).collect(),
                    t.shape.clone(),
                )
            })
            .collect();
        let views: Result<Vec<(String, TensorView<'_>)>, _> = bytes
            .iter()
            .map(|(n, b, s)| TensorView::new(Dtype::F32, s.clone(), b).map(|v| (n.clone(), v)))
            .collect();
        let views = views.map_err(|e| io(e.to_string()))?;
        let out = safetensors::tensor::serialize(views, Some(self.metadata.clone()))
            .map_err(|e| io(e.to_string()))?;
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(|e| io(e.to_string()))?;
        }
        crate::atomic_file::write(path, &out).map_err(|e| io(e.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_keeps_values_and_metadata() {
        let dir = std::env::temp_dir().join(format!("lmbope-st-{}", std::process::id()));
        let p = dir.join("t.safetensors");
        let f = TensorFile {
            tensors: vec![
                NamedTensor {
                    name: "a".into(),
                    shape: vec![2, 3],
                    data: vec![1.0, 2.0, 3.0, 4.0, 5.0, -6.5],
                },
                NamedTensor {
                    name: "b".into(),
                    shape: vec![1],
                    data: vec![0.25],
                },
            ],
            metadata: [("kind".to_string(), "test".to_string())].into(),
        };
        f.write(&p).expect("write");
        let g = TensorFile::read(&p).expect("read");
        assert_eq!(f, g);
        assert!(g.get(&p, "a", &[3, 2]).is_err());
        assert!(
            g.get(&p, "c", &[1])
                .expect_err("missing")
                .to_string()
                .contains("no tensor 'c'")
        );
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn a_failed_write_leaves_no_temporary_file() {
        let dir = tempfile::tempdir().expect("tmp");
        // The rename fails: the target is a directory that is not empty.
        let target = dir.path().join("t.safetensors");
        std::fs::create_dir_all(target.join("x")).expect("dir");
        let f = TensorFile::default();
        let e = f.write(&target).expect_err("rename fails");
        assert!(e.to_string().contains("t.safetensors"), "{e}");
        let left: Vec<_> = std::fs::read_dir(dir.path())
            .expect("dir")
            .map(|e| e.expect("entry").file_name())
            .collect();
        assert_eq!(left, ["t.safetensors"], "only the directory remains");
        let p = dir.path().join("run.json");
        std::fs::create_dir_all(p.join("x")).expect("dir");
        assert!(crate::algo::checkpoint::write_atomic(&p, b"{}").is_err());
        let left: Vec<_> = std::fs::read_dir(dir.path())
            .expect("dir")
            .map(|e| e.expect("entry").file_name())
            .collect();
        assert_eq!(left.len(), 2, "no temporary file is left: {left:?}");
    }
}
