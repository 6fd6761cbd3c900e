/// Why the renderer could not be built or could not render a frame.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RenderError {
    /// A [`crate::RenderConfig`] field is out of range.
    #[error("render config: `{field}` {reason}")]
    Config {
        /// The offending field's name, as in the `[render]` TOML table.
        field: &'static str,
        /// What is wrong with its value.
        reason: String,
    },
    /// The camera model cannot be rendered (zero size, field of view out of range, ...).
    #[error("camera model: `{field}` {reason}")]
    Camera {
        /// The offending [`msgs::CameraModel`] field.
        field: &'static str,
        /// What is wrong with its value.
        reason: String,
    },
    /// The pad texture or the pad's size is unusable.
    #[error("pad: {0}")]
    Pad(String),
    /// A [`crate::GrayImage`] whose pixel buffer does not match its size.
    #[error("gray image: {0}")]
    Image(String),
    /// The caller's output buffer or stride cannot hold a frame.
    #[error("output buffer: {0}")]
    Buffer(String),
    /// The [`crate::View`] holds non-finite values or an attitude that is not a rotation.
    #[error("view: `{field}` {reason}")]
    View {
        /// The offending [`crate::View`] field.
        field: &'static str,
        /// What is wrong with its value.
        reason: String,
    },
}
