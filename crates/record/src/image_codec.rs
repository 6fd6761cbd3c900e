//! Camera frames in and out: tight copies, PNG and JPEG, Foxglove's raw encoding names.

use std::io::Cursor;

use msgs::PixelFormat;

/// A camera frame read back from a log, pixels tightly packed (row stride = width × bytes per
/// pixel).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DecodedImage {
    /// The message's log time (the frame's capture time).
    pub log_time_ns: u64,
    /// Frame id of the message (`camera` for touchdown's frames).
    pub frame_id: String,
    pub width_px: u32,
    pub height_px: u32,
    /// Layout of `data`. PNG and JPEG frames decode to gray or RGB (a BGR frame comes back RGB).
    pub format: PixelFormat,
    /// How the frame was stored: a RawImage encoding (`mono8`, `rgb8`, `bgr8`) or a
    /// CompressedImage format (`png`, `jpeg`).
    pub encoding: String,
    /// Pixels, `height_px` rows of `width_px × format.bytes_per_pixel()` bytes.
    pub data: Vec<u8>,
}

/// Foxglove RawImage encoding name of a pixel format.
pub(crate) fn raw_encoding_name(format: PixelFormat) -> &'static str {
    match format {
        PixelFormat::Gray8 => "mono8",
        PixelFormat::Rgb8 => "rgb8",
        PixelFormat::Bgr8 => "bgr8",
    }
}

/// Pixel format of a Foxglove RawImage encoding name (only the ones touchdown writes).
pub(crate) fn format_of_raw_encoding(encoding: &str) -> Option<PixelFormat> {
    match encoding {
        "mono8" | "8UC1" => Some(PixelFormat::Gray8),
        "rgb8" => Some(PixelFormat::Rgb8),
        "bgr8" | "8UC3" => Some(PixelFormat::Bgr8),
        _ => None,
    }
}

/// Copies a frame with any row stride into tightly packed rows, checking the sizes.
pub(crate) fn tight_copy(
    width_px: u32,
    height_px: u32,
    stride_bytes: u32,
    format: PixelFormat,
    data: &[u8],
) -> Result<Vec<u8>, String> {
    if width_px == 0 || height_px == 0 {
        return Err(format!("empty frame {width_px}×{height_px}"));
    }
    let row = width_px as usize * format.bytes_per_pixel();
    let stride = stride_bytes as usize;
    if stride < row {
        return Err(format!(
            "stride {stride} B is shorter than a row of {row} B"
        ));
    }
    // The last row needs only `row` bytes, not a full stride.
    let needed = stride * (height_px as usize - 1) + row;
    if data.len() < needed {
        return Err(format!(
            "{} B of data for a {width_px}×{height_px} frame with stride {stride} B (needs {needed} B)",
            data.len()
        ));
    }
    if stride == row {
        return Ok(data[..row * height_px as usize].to_vec());
    }
    let mut out = Vec::with_capacity(row * height_px as usize);
    for y in 0..height_px as usize {
        out.extend_from_slice(&data[y * stride..y * stride + row]);
    }
    Ok(out)
}

/// BGR → RGB in place (PNG has no BGR).
fn swap_red_blue(data: &mut [u8]) {
    for px in data.chunks_exact_mut(3) {
        px.swap(0, 2);
    }
}

/// Encodes a tightly packed frame as PNG (8-bit gray or RGB; BGR is swapped to RGB).
pub(crate) fn encode_png(
    width_px: u32,
    height_px: u32,
    format: PixelFormat,
    mut data: Vec<u8>,
) -> Result<Vec<u8>, String> {
    let colour = match format {
        PixelFormat::Gray8 => png::ColorType::Grayscale,
        PixelFormat::Rgb8 => png::ColorType::Rgb,
        PixelFormat::Bgr8 => {
            swap_red_blue(&mut data);
            png::ColorType::Rgb
        }
    };
    let mut out = Vec::with_capacity(data.len() / 2);
    let mut encoder = png::Encoder::new(&mut out, width_px, height_px);
    encoder.set_color(colour);
    encoder.set_depth(png::BitDepth::Eight);
    // The writer thread has a frame period for each frame; Fast keeps PNG well inside it.
    encoder.set_compression(png::Compression::Fast);
    let mut writer = encoder
        .write_header()
        .map_err(|e| format!("PNG header: {e}"))?;
    writer
        .write_image_data(&data)
        .map_err(|e| format!("PNG data: {e}"))?;
    writer.finish().map_err(|e| format!("PNG end: {e}"))?;
    Ok(out)
}

/// Encodes a tightly packed frame as baseline JPEG.
pub(crate) fn encode_jpeg(
    width_px: u32,
    height_px: u32,
    format: PixelFormat,
    data: &[u8],
    quality: u8,
) -> Result<Vec<u8>, String> {
    let (Ok(width), Ok(height)) = (u16::try_from(width_px), u16::try_from(height_px)) else {
        return Err(format!(
            "{width_px}×{height_px} is too large for JPEG (65535 at most)"
        ));
    };
    let colour = match format {
        PixelFormat::Gray8 => jpeg_encoder::ColorType::Luma,
        PixelFormat::Rgb8 => jpeg_encoder::ColorType::Rgb,
        PixelFormat::Bgr8 => jpeg_encoder::ColorType::Bgr,
    };
    let mut out = Vec::with_capacity(data.len() / 8);
    jpeg_encoder::Encoder::new(&mut out, quality)
        .encode(data, width, height, colour)
        .map_err(|e| format!("JPEG: {e}"))?;
    Ok(out)
}

/// A decoded compressed frame: width, height, format, tight pixels.
pub(crate) type Pixels = (u32, u32, PixelFormat, Vec<u8>);

/// Decodes an 8-bit gray or RGB PNG.
pub(crate) fn decode_png(bytes: &[u8]) -> Result<Pixels, String> {
    let decoder = png::Decoder::new(Cursor::new(bytes));
    let mut reader = decoder
        .read_info()
        .map_err(|e| format!("PNG header: {e}"))?;
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| "PNG too large for memory".to_string())?;
    let mut buf = vec![0; size];
    let info = reader
        .next_frame(&mut buf)
        .map_err(|e| format!("PNG data: {e}"))?;
    let format = match (info.color_type, info.bit_depth) {
        (png::ColorType::Grayscale, png::BitDepth::Eight) => PixelFormat::Gray8,
        (png::ColorType::Rgb, png::BitDepth::Eight) => PixelFormat::Rgb8,
        (colour, depth) => return Err(format!("unsupported PNG {colour:?} at {depth:?}")),
    };
    let row = info.width as usize * format.bytes_per_pixel();
    let mut data = Vec::with_capacity(row * info.height as usize);
    for line in buf.chunks(info.line_size).take(info.height as usize) {
        data.extend_from_slice(&line[..row.min(line.len())]);
    }
    Ok((info.width, info.height, format, data))
}

/// Decodes an 8-bit gray or RGB JPEG.
pub(crate) fn decode_jpeg(bytes: &[u8]) -> Result<Pixels, String> {
    let mut decoder = jpeg_decoder::Decoder::new(Cursor::new(bytes));
    let data = decoder.decode().map_err(|e| format!("JPEG: {e}"))?;
    let info = decoder
        .info()
        .ok_or_else(|| "JPEG without a frame header".to_string())?;
    let format = match info.pixel_format {
        jpeg_decoder::PixelFormat::L8 => PixelFormat::Gray8,
        jpeg_decoder::PixelFormat::RGB24 => PixelFormat::Rgb8,
        other => return Err(format!("unsupported JPEG pixel format {other:?}")),
    };
    Ok((u32::from(info.width), u32::from(info.height), format, data))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gradient(width: u32, height: u32, format: PixelFormat) -> Vec<u8> {
        let bpp = format.bytes_per_pixel();
        (0..width as usize * height as usize * bpp)
            .map(|i| ((i * 7) % 251) as u8)
            .collect()
    }

    #[test]
    fn tight_copy_drops_row_padding_and_checks_sizes() {
        // 3×2 gray with a 5-byte stride: rows "abc.." and "def" (the last row may be short).
        let data = [1, 2, 3, 99, 99, 4, 5, 6];
        assert_eq!(
            tight_copy(3, 2, 5, PixelFormat::Gray8, &data).unwrap(),
            [1, 2, 3, 4, 5, 6]
        );
        assert!(tight_copy(3, 2, 5, PixelFormat::Gray8, &data[..7]).is_err());
        assert!(tight_copy(3, 2, 2, PixelFormat::Gray8, &data).is_err());
        assert!(tight_copy(0, 2, 5, PixelFormat::Gray8, &data).is_err());
    }

    #[test]
    fn png_round_trips_every_format_bit_exactly() {
        for format in [PixelFormat::Gray8, PixelFormat::Rgb8, PixelFormat::Bgr8] {
            let data = gradient(37, 21, format);
            let png = encode_png(37, 21, format, data.clone()).unwrap();
            let (w, h, decoded_format, decoded) = decode_png(&png).unwrap();
            assert_eq!((w, h), (37, 21));
            let mut expected = data;
            if format == PixelFormat::Bgr8 {
                swap_red_blue(&mut expected);
                assert_eq!(decoded_format, PixelFormat::Rgb8);
            } else {
                assert_eq!(decoded_format, format);
            }
            assert_eq!(decoded, expected, "{format:?}");
        }
    }

    #[test]
    fn jpeg_round_trips_size_and_is_close() {
        // A smooth image so that JPEG's error stays small.
        let (w, h) = (64u32, 48u32);
        let data: Vec<u8> = (0..h)
            .flat_map(|y| (0..w).flat_map(move |x| [(x * 3) as u8, (y * 4) as u8, 128]))
            .collect();
        let jpeg = encode_jpeg(w, h, PixelFormat::Rgb8, &data, 95).unwrap();
        assert!(jpeg.len() < data.len() / 4, "{} B", jpeg.len());
        let (dw, dh, format, decoded) = decode_jpeg(&jpeg).unwrap();
        assert_eq!((dw, dh, format), (w, h, PixelFormat::Rgb8));
        let max_error = data
            .iter()
            .zip(&decoded)
            .map(|(a, b)| a.abs_diff(*b))
            .max()
            .unwrap();
        assert!(max_error <= 12, "max error {max_error}");
    }

    #[test]
    fn garbage_does_not_decode() {
        assert!(decode_png(b"not a png").is_err());
        assert!(decode_jpeg(b"not a jpeg").is_err());
    }
}
