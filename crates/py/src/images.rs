//! Camera frames from a log's bytes: `foxglove.RawImage` read in place (one copy, straight
//! into the caller's buffer), anything else (`foxglove.CompressedImage` PNG/JPEG) through the
//! `record` crate's decoder. Colour frames come out RGB.

use msgs::PixelFormat;

/// Size and layout of a decoded frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shape {
    pub width_px: u32,
    pub height_px: u32,
    /// 1 (gray) or 3 (RGB).
    pub channels: usize,
}

impl Shape {
    /// Bytes of a tightly packed frame.
    pub fn bytes(&self) -> usize {
        self.width_px as usize * self.height_px as usize * self.channels
    }
}

/// A RawImage's fields, borrowed from the message.
struct Raw<'a> {
    width_px: u32,
    height_px: u32,
    encoding: &'a str,
    step: u32,
    data: &'a [u8],
}

fn varint(b: &[u8], at: &mut usize) -> Result<u64, String> {
    let mut v = 0u64;
    for shift in (0..64).step_by(7) {
        let byte = *b.get(*at).ok_or("protobuf: varint cut off")?;
        *at += 1;
        v |= u64::from(byte & 0x7f) << shift;
        if byte & 0x80 == 0 {
            return Ok(v);
        }
    }
    Err("protobuf: varint too long".into())
}

/// Reads the fields of a `foxglove.RawImage` (timestamp 1, width 2, height 3, encoding 4,
/// step 5, data 6, frame_id 7) without copying the pixels.
fn parse_raw(b: &[u8]) -> Result<Raw<'_>, String> {
    let mut raw = Raw {
        width_px: 0,
        height_px: 0,
        encoding: "",
        step: 0,
        data: &[],
    };
    let mut at = 0;
    while at < b.len() {
        let key = varint(b, &mut at)?;
        let (field, wire) = (key >> 3, key & 7);
        match wire {
            0 => {
                varint(b, &mut at)?;
            }
            1 => at += 8,
            2 => {
                let len = usize::try_from(varint(b, &mut at)?)
                    .map_err(|_| "protobuf: length too large")?;
                let value = at
                    .checked_add(len)
                    .and_then(|end| b.get(at..end))
                    .ok_or("protobuf: field runs past the message")?;
                at += len;
                match field {
                    4 => {
                        raw.encoding = std::str::from_utf8(value)
                            .map_err(|_| "RawImage: encoding is not UTF-8")?
                    }
                    6 => raw.data = value,
                    _ => {}
                }
            }
            5 => {
                let value = b.get(at..at + 4).ok_or("protobuf: fixed32 cut off")?;
                let v = u32::from_le_bytes([value[0], value[1], value[2], value[3]]);
                at += 4;
                match field {
                    2 => raw.width_px = v,
                    3 => raw.height_px = v,
                    5 => raw.step = v,
                    _ => {}
                }
            }
            other => return Err(format!("protobuf: unsupported wire type {other}")),
        }
    }
    if at > b.len() {
        return Err("protobuf: field runs past the message".into());
    }
    Ok(raw)
}

/// Layout of a RawImage encoding: (channels, stored as BGR).
fn raw_layout(encoding: &str) -> Option<(usize, bool)> {
    match encoding {
        "mono8" | "8UC1" => Some((1, false)),
        "rgb8" => Some((3, false)),
        "bgr8" | "8UC3" => Some((3, true)),
        _ => None,
    }
}

/// The shape of a frame (decoding it fully only when it is not a RawImage).
pub fn shape(
    schema_name: &str,
    topic: &str,
    log_time_ns: u64,
    bytes: &[u8],
) -> Result<Shape, String> {
    if schema_name == "foxglove.RawImage" {
        let raw = parse_raw(bytes)?;
        let (channels, _) = raw_layout(raw.encoding)
            .ok_or_else(|| format!("unsupported raw encoding {:?}", raw.encoding))?;
        return Ok(Shape {
            width_px: raw.width_px,
            height_px: raw.height_px,
            channels,
        });
    }
    decode(schema_name, topic, log_time_ns, bytes).map(|(s, _)| s)
}

/// Decodes a frame into new memory.
pub fn decode(
    schema_name: &str,
    topic: &str,
    log_time_ns: u64,
    bytes: &[u8],
) -> Result<(Shape, Vec<u8>), String> {
    if schema_name == "foxglove.RawImage" {
        let s = shape(schema_name, topic, log_time_ns, bytes)?;
        let mut out = vec![0u8; s.bytes()];
        decode_into(schema_name, topic, log_time_ns, bytes, s, &mut out)?;
        return Ok((s, out));
    }
    // Everything else through the record crate: a one-message log of that schema.
    let log = record::Log {
        channels: vec![record::ChannelInfo {
            id: 0,
            topic: topic.to_string(),
            schema_name: schema_name.to_string(),
            schema_encoding: String::new(),
            schema: Vec::new(),
            message_encoding: String::new(),
            count: 1,
        }],
        messages: vec![record::LogMessage {
            channel: 0,
            log_time_ns,
            publish_time_ns: log_time_ns,
            sequence: 0,
            data: bytes.to_vec(),
        }],
        ..record::Log::default()
    };
    let image = log
        .images(topic)
        .next()
        .ok_or("no image decoded")?
        .map_err(|e| e.to_string())?;
    let mut data = image.data;
    let channels = match image.format {
        PixelFormat::Gray8 => 1,
        PixelFormat::Rgb8 => 3,
        PixelFormat::Bgr8 => {
            for px in data.chunks_exact_mut(3) {
                px.swap(0, 2);
            }
            3
        }
    };
    Ok((
        Shape {
            width_px: image.width_px,
            height_px: image.height_px,
            channels,
        },
        data,
    ))
}

/// Decodes a frame of the expected `shape` into `out` (exactly `shape.bytes()` long).
pub fn decode_into(
    schema_name: &str,
    topic: &str,
    log_time_ns: u64,
    bytes: &[u8],
    expected: Shape,
    out: &mut [u8],
) -> Result<(), String> {
    let mismatch = |got: Shape| {
        format!(
            "frame at {log_time_ns} ns is {}×{}×{}, the first one {}×{}×{}: frames of \
             different sizes cannot be stacked (use image(i))",
            got.height_px,
            got.width_px,
            got.channels,
            expected.height_px,
            expected.width_px,
            expected.channels
        )
    };
    if out.len() != expected.bytes() {
        return Err(format!(
            "output of {} bytes for a frame of {}",
            out.len(),
            expected.bytes()
        ));
    }
    if schema_name != "foxglove.RawImage" {
        let (got, data) = decode(schema_name, topic, log_time_ns, bytes)?;
        if got != expected {
            return Err(mismatch(got));
        }
        out.copy_from_slice(&data);
        return Ok(());
    }
    let raw = parse_raw(bytes)?;
    let (channels, bgr) = raw_layout(raw.encoding)
        .ok_or_else(|| format!("unsupported raw encoding {:?}", raw.encoding))?;
    let got = Shape {
        width_px: raw.width_px,
        height_px: raw.height_px,
        channels,
    };
    if got != expected {
        return Err(mismatch(got));
    }
    if got.bytes() == 0 {
        return Err(format!("empty frame {}×{}", raw.width_px, raw.height_px));
    }
    let row = raw.width_px as usize * channels;
    let step = raw.step as usize;
    if step < row {
        return Err(format!("stride {step} B is shorter than a row of {row} B"));
    }
    let needed = step * (raw.height_px as usize - 1) + row;
    if raw.data.len() < needed {
        return Err(format!(
            "{} B of pixels for a {}×{} frame with stride {step} B (needs {needed} B)",
            raw.data.len(),
            raw.width_px,
            raw.height_px
        ));
    }
    if step == row {
        out.copy_from_slice(&raw.data[..out.len()]);
    } else {
        for (y, dst) in out.chunks_exact_mut(row).enumerate() {
            dst.copy_from_slice(&raw.data[y * step..y * step + row]);
        }
    }
    if bgr {
        for px in out.chunks_exact_mut(3) {
            px.swap(0, 2);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;
    use std::path::Path;

    use msgs::{LandedState, PixelFormat, Telemetry};
    use record::{ChunkDecoder, ImageEncoding, RecordConfig, Recorder};

    /// Writes a log like a run's: frames (of `format`) and a JSON topic, in small chunks.
    fn write_log(path: &Path, frames: u64, format: PixelFormat, encoding: ImageEncoding) {
        let config = RecordConfig {
            chunk_size_bytes: 16 << 10,
            queue_capacity: 1000,
            image_encoding: encoding,
            ..RecordConfig::default()
        };
        let rec = Recorder::create(path, &config, &BTreeMap::new()).unwrap();
        let (w, h) = (64u32, 48u32);
        let bpp = format.bytes_per_pixel();
        for k in 0..frames {
            let t_ns = k * 100_000_000;
            let pixels: Vec<u8> = (0..(w * h) as usize * bpp)
                .map(|i| ((i as u64 * 31 + k * 7) % 251) as u8)
                .collect();
            assert!(rec.image(
                "/camera/image",
                t_ns,
                "camera",
                w,
                h,
                w * bpp as u32,
                format,
                &pixels
            ));
            let telemetry = Telemetry {
                t_ns,
                link_ok: true,
                armed: k % 2 == 0,
                offboard: false,
                landed: LandedState::InAir,
                height_m: Some(k as f64 * 0.5),
                roll_rad: 0.01 * k as f64,
                pitch_rad: 0.0,
                yaw_rad: -0.5,
                velocity_body_mps: Some([1.0, 2.0, k as f64]),
                position_ned_m: None,
                fcu_landing: false,
            };
            rec.json("/telemetry", t_ns, &telemetry).unwrap();
        }
        rec.finish().unwrap();
    }

    /// Frames located by `record::read_selected` decode to what was written, raw (gray, RGB,
    /// BGR → RGB) and PNG alike, and the in-place RawImage path agrees with the record crate's
    /// decoder.
    #[test]
    fn frames_decode_to_the_pixels_written() {
        let dir = tempfile::tempdir().unwrap();
        for (format, encoding) in [
            (PixelFormat::Gray8, ImageEncoding::Raw),
            (PixelFormat::Rgb8, ImageEncoding::Raw),
            (PixelFormat::Bgr8, ImageEncoding::Raw),
            (PixelFormat::Gray8, ImageEncoding::Png),
            (PixelFormat::Bgr8, ImageEncoding::Png),
        ] {
            let path = dir.path().join(format!("{format:?}-{encoding:?}.mcap"));
            write_log(&path, 6, format, encoding);
            let log = record::read_selected(&path, 2, |c| c.message_encoding == "json").unwrap();
            let ch = log.channel_index("/camera/image").unwrap();
            let schema = &log.channels[ch].schema_name;
            let expected = record::read(&path).unwrap();
            let decoded: Vec<record::DecodedImage> = expected
                .images("/camera/image")
                .map(|r| r.unwrap())
                .collect();
            assert_eq!(log.located[ch].len(), decoded.len());
            let mut decoder = ChunkDecoder::default();
            let mut chunk = Vec::new();
            for (k, (r, want)) in log.located[ch].iter().zip(&decoded).enumerate() {
                let c = r.chunk.unwrap();
                log.load_chunk(c, &mut decoder, &mut chunk).unwrap();
                let bytes = log.message_data(r, Some(&chunk)).unwrap();
                let (shape, pixels) =
                    super::decode(schema, "/camera/image", r.log_time_ns, &bytes).unwrap();
                assert_eq!((shape.width_px, shape.height_px), (64, 48));
                let mut rgb = want.data.clone();
                if want.format == PixelFormat::Bgr8 {
                    for px in rgb.chunks_exact_mut(3) {
                        px.swap(0, 2);
                    }
                }
                assert_eq!(pixels, rgb, "{format:?} {encoding:?} frame {k}");
                // What was written, RGB for colour.
                let bpp = format.bytes_per_pixel();
                let mut written: Vec<u8> = (0..64 * 48 * bpp)
                    .map(|i| ((i as u64 * 31 + k as u64 * 7) % 251) as u8)
                    .collect();
                if format == PixelFormat::Bgr8 {
                    for px in written.chunks_exact_mut(3) {
                        px.swap(0, 2);
                    }
                }
                assert_eq!(pixels, written);
                let mut out = vec![0u8; shape.bytes()];
                super::decode_into(schema, "/camera/image", 0, &bytes, shape, &mut out).unwrap();
                assert_eq!(out, pixels);
                let other = super::Shape {
                    width_px: 32,
                    ..shape
                };
                let mut small = vec![0u8; other.bytes()];
                assert!(
                    super::decode_into(schema, "/camera/image", 0, &bytes, other, &mut small)
                        .is_err()
                );
            }
        }
    }

    #[test]
    fn garbage_image_messages_are_errors_not_panics() {
        for bytes in [
            &b""[..],
            &b"\xff\xff\xff"[..],
            &b"\x32\xff\x01"[..],
            &[0x15, 1, 2][..],
        ] {
            assert!(super::decode("foxglove.RawImage", "/x", 0, bytes).is_err());
            assert!(super::decode("foxglove.CompressedImage", "/x", 0, bytes).is_err());
        }
    }
}
