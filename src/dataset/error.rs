//! Dataset errors: each names the file, the key and what was expected.

/// What went wrong reading, checking or writing a dataset.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// The path does not exist.
    #[error("dataset not found: {0}")]
    NotFound(String),
    /// HDF5 refused the file (truncated, corrupt, not HDF5) or a read failed.
    #[error("{file}: {detail}")]
    Hdf5 {
        /// The file.
        file: String,
        /// What HDF5 said, and about which key.
        detail: String,
    },
    /// A required key is absent.
    #[error("{file}: missing key '{key}' ({expected})")]
    MissingKey {
        /// The file.
        file: String,
        /// The key.
        key: String,
        /// What it should hold.
        expected: String,
    },
    /// Arrays of the wrong shape or of different lengths.
    #[error("{what}: {detail}")]
    Shape {
        /// The file and key, or the episode.
        what: String,
        /// What was found and what was expected.
        detail: String,
    },
    /// NaN or infinity in the data.
    #[error(
        "{file}: key '{key}' holds {value} at row {row}, column {col}; \
         pass --drop-nonfinite to drop the episodes that hold such values"
    )]
    NonFinite {
        /// The file.
        file: String,
        /// The key.
        key: String,
        /// Row (step) index in that key.
        row: usize,
        /// Column.
        col: usize,
        /// The value found.
        value: f64,
    },
    /// The dataset holds no episode.
    #[error("{0}: the dataset holds no episode")]
    Empty(String),
    /// Metadata (Minari's metadata.json) is missing or malformed.
    #[error("{file}: {detail}")]
    Metadata {
        /// The file.
        file: String,
        /// What is wrong.
        detail: String,
    },
    /// Datasets or a dataset and a task do not fit together.
    #[error("{0}")]
    Mismatch(String),
    /// Writing failed.
    #[error("writing {path}: {detail}")]
    Write {
        /// The output path.
        path: String,
        /// What failed.
        detail: String,
    },
}
