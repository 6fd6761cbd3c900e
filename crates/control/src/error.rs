/// Errors of the control crate: only configuration can be wrong; a flight step never fails.
#[derive(Debug, thiserror::Error)]
pub enum ControlError {
    #[error("control config: {0}")]
    Config(String),
}
