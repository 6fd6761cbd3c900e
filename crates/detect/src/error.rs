use std::path::PathBuf;

/// Why the detector could not run at all (as opposed to a [`crate::Miss`], which is a frame
/// in which the pad was not found).
#[derive(Debug, thiserror::Error)]
pub enum DetectError {
    /// The caller's frame buffer does not match its declared layout.
    #[error("invalid frame: {0}")]
    InvalidFrame(String),
    /// A template image could not be read or is unusable.
    #[error("pad template {path}: {reason}")]
    Template { path: PathBuf, reason: String },
    /// A configuration value is out of range.
    #[error("detector config: {0}")]
    Config(String),
    /// The camera model cannot be used (a lens that does not invert, intrinsics in halves).
    #[error("{0}")]
    Camera(String),
    /// OpenCV reported an error while doing `context`.
    #[error("OpenCV failed while {context}: {source}")]
    OpenCv {
        context: &'static str,
        #[source]
        source: opencv::Error,
    },
}

pub(crate) trait CvContext<T> {
    fn cv(self, context: &'static str) -> Result<T, DetectError>;
}

impl<T> CvContext<T> for opencv::Result<T> {
    fn cv(self, context: &'static str) -> Result<T, DetectError> {
        self.map_err(|source| DetectError::OpenCv { context, source })
    }
}
