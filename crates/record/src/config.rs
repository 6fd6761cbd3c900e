//! What the recorder writes and how often it flushes.

use serde::{Deserialize, Serialize};

use crate::RecordError;

/// How camera frames are stored.
///
/// In TOML: `image_encoding = "raw"`, `image_encoding = "png"` or
/// `image_encoding = { jpeg = { quality = 85 } }`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase", deny_unknown_fields)]
pub enum ImageEncoding {
    /// `foxglove.RawImage`, pixels as captured (zstd still compresses the chunk).
    #[default]
    Raw,
    /// `foxglove.CompressedImage`, lossless PNG (8-bit gray or RGB).
    Png,
    /// `foxglove.CompressedImage`, lossy JPEG.
    Jpeg {
        /// 1 (smallest) to 100 (best).
        quality: u8,
    },
}

/// Recorder settings (`[record]` in the run's config).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RecordConfig {
    /// Keep every Nth camera frame per image topic (1 = all). The first frame is always kept.
    pub image_every_n: u32,
    /// How frames are stored.
    pub image_encoding: ImageEncoding,
    /// Camera frames that may wait for the writer thread at once; a frame that finds the queue
    /// full is dropped and counted. Control messages do not count against it: they are never
    /// dropped.
    pub queue_capacity: usize,
    /// Longest time data waits in an open chunk before the writer closes the chunk and flushes
    /// the file, seconds (wall clock, in the writer thread). A killed run loses at most this.
    pub flush_interval_s: f64,
    /// Uncompressed size at which a chunk is closed early, bytes.
    pub chunk_size_bytes: u64,
}

impl Default for RecordConfig {
    fn default() -> Self {
        Self {
            image_every_n: 1,
            image_encoding: ImageEncoding::Raw,
            queue_capacity: 8,
            flush_interval_s: 0.5,
            chunk_size_bytes: 1 << 20,
        }
    }
}

impl RecordConfig {
    /// Largest accepted `chunk_size_bytes`: the reader refuses records above 1 GiB.
    pub const MAX_CHUNK_SIZE_BYTES: u64 = 256 << 20;

    /// Checks every field; the error names the field and what is wrong with it.
    pub fn validate(&self) -> Result<(), RecordError> {
        let invalid =
            |field: &'static str, reason: String| RecordError::InvalidConfig { field, reason };
        if self.image_every_n == 0 {
            return Err(invalid("image_every_n", "must be at least 1".into()));
        }
        if let ImageEncoding::Jpeg { quality } = self.image_encoding
            && !(1..=100).contains(&quality)
        {
            return Err(invalid(
                "image_encoding.jpeg.quality",
                format!("{quality} is outside 1..=100"),
            ));
        }
        if self.queue_capacity == 0 {
            return Err(invalid("queue_capacity", "must be at least 1".into()));
        }
        if !(self.flush_interval_s.is_finite()
            && self.flush_interval_s > 0.0
            && self.flush_interval_s <= 1.0)
        {
            return Err(invalid(
                "flush_interval_s",
                format!(
                    "{} is outside (0, 1] s (a killed run may lose at most a second)",
                    self.flush_interval_s
                ),
            ));
        }
        if self.chunk_size_bytes == 0 || self.chunk_size_bytes > Self::MAX_CHUNK_SIZE_BYTES {
            return Err(invalid(
                "chunk_size_bytes",
                format!(
                    "{} is outside 1..={}",
                    self.chunk_size_bytes,
                    Self::MAX_CHUNK_SIZE_BYTES
                ),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_valid_and_round_trips_through_json() {
        let config = RecordConfig::default();
        config.validate().unwrap();
        let text = serde_json::to_string(&config).unwrap();
        assert_eq!(serde_json::from_str::<RecordConfig>(&text).unwrap(), config);
    }

    #[test]
    fn encodings_parse_from_their_documented_forms() {
        let raw: RecordConfig = serde_json::from_str(r#"{"image_encoding":"raw"}"#).unwrap();
        assert_eq!(raw.image_encoding, ImageEncoding::Raw);
        let png: RecordConfig = serde_json::from_str(r#"{"image_encoding":"png"}"#).unwrap();
        assert_eq!(png.image_encoding, ImageEncoding::Png);
        let jpeg: RecordConfig =
            serde_json::from_str(r#"{"image_encoding":{"jpeg":{"quality":70}}}"#).unwrap();
        assert_eq!(jpeg.image_encoding, ImageEncoding::Jpeg { quality: 70 });
        assert!(serde_json::from_str::<RecordConfig>(r#"{"image_every":2}"#).is_err());
    }

    #[test]
    fn validate_names_the_bad_field() {
        let cases: [(RecordConfig, &str); 6] = [
            (
                RecordConfig {
                    image_every_n: 0,
                    ..Default::default()
                },
                "image_every_n",
            ),
            (
                RecordConfig {
                    image_encoding: ImageEncoding::Jpeg { quality: 0 },
                    ..Default::default()
                },
                "image_encoding.jpeg.quality",
            ),
            (
                RecordConfig {
                    queue_capacity: 0,
                    ..Default::default()
                },
                "queue_capacity",
            ),
            (
                RecordConfig {
                    flush_interval_s: 1.5,
                    ..Default::default()
                },
                "flush_interval_s",
            ),
            (
                RecordConfig {
                    flush_interval_s: f64::NAN,
                    ..Default::default()
                },
                "flush_interval_s",
            ),
            (
                RecordConfig {
                    chunk_size_bytes: 0,
                    ..Default::default()
                },
                "chunk_size_bytes",
            ),
        ];
        for (config, field) in cases {
            match config.validate() {
                Err(RecordError::InvalidConfig { field: f, .. }) => assert_eq!(f, field),
                other => panic!("{field}: expected InvalidConfig, got {other:?}"),
            }
        }
    }
}
