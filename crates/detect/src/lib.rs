//! Landing-pad detection.
//!
//! A [`PadTemplate`] (an image file or the built-in pad) is matched against each [`Frame`] with
//! OpenCV features (SIFT by default; ORB, BRISK, AKAZE), Lowe's ratio test and a RANSAC
//! homography. The homography maps the template's corners and centre into the frame
//! ([`msgs::PadObservation`]), after sanity checks that turn a wrong homography into a
//! [`Miss`] with its reason instead of a wrong pad. With a [`RoiHint`] from the tracker only a
//! window around the pad is searched. A [`MarkerDetector`] finds an ArUco or AprilTag marker
//! nested in the pad, for when the camera is too close to see the pad whole.

mod detector;
mod error;
mod frame;
pub mod geometry;
pub mod image_file;
pub mod marker;
pub mod pad;
pub mod scene;
mod template;

pub use detector::{
    AkazeParams, BriskParams, Detection, Detector, DetectorConfig, DetectorKind, Miss, OrbParams,
    Region, RoiConfig, RoiHint, SiftParams,
};
pub use error::DetectError;
pub use frame::Frame;
pub use geometry::{Degenerate, SanityLimits};
pub use marker::{
    MarkerDetection, MarkerDetector, MarkerDictionary, MarkerMiss, MarkerPattern, MarkerSearch,
    MarkerSighting, MarkerSpec,
};
pub use template::PadTemplate;
