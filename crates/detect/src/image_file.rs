//! PNG and JPEG files in pure Rust, so that the flight build does not link OpenCV's imgcodecs:
//! Debian's brings about 115 more shared libraries (GDAL, OpenEXR, ...) and about 38 MB of
//! resident memory into every process that links it, for reading one template.

use std::ffi::c_void;
use std::fs::File;
use std::io::{BufReader, BufWriter, Read};
use std::path::Path;

use opencv::core::{self, Mat};
use opencv::prelude::*;

/// Why an image file could not be read or written (the caller names the file).
#[derive(Debug, thiserror::Error)]
pub enum ImageFileError {
    #[error("{0}")]
    Io(#[from] std::io::Error),
    #[error("not a PNG or JPEG file (touchdown reads those two)")]
    UnknownFormat,
    #[error("{0}")]
    Decode(String),
    #[error("{width} × {height} px is larger than {max_side_px} px a side; scale it down")]
    TooLarge {
        width: u32,
        height: u32,
        max_side_px: u32,
    },
    #[error("{0}")]
    Encode(String),
    #[error("OpenCV failed while {context}: {source}")]
    OpenCv {
        context: &'static str,
        #[source]
        source: opencv::Error,
    },
}

fn cv<T>(r: opencv::Result<T>, context: &'static str) -> Result<T, ImageFileError> {
    r.map_err(|source| ImageFileError::OpenCv { context, source })
}

/// Channel layouts a read image can have, in OpenCV's order (as `imread(IMREAD_UNCHANGED)`
/// gives them, 8 bit).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Layout {
    Gray,
    Bgr,
    Bgra,
}

impl Layout {
    fn channels(self) -> usize {
        match self {
            Layout::Gray => 1,
            Layout::Bgr => 3,
            Layout::Bgra => 4,
        }
    }
}

/// Reads a PNG or JPEG (by its first bytes, not its name) into an 8-bit gray, BGR or BGRA
/// `Mat`. The size is checked from the header, before any pixel is decoded.
pub fn read(path: &Path, max_side_px: u32) -> Result<Mat, ImageFileError> {
    let mut magic = [0u8; 8];
    let n = File::open(path)?.read(&mut magic)?;
    let magic = &magic[..n];
    let (width, height, layout, pixels) = if magic.starts_with(b"\x89PNG\r\n\x1a\n") {
        read_png(path, max_side_px)?
    } else if magic.starts_with(&[0xff, 0xd8, 0xff]) {
        read_jpeg(path, max_side_px)?
    } else {
        return Err(ImageFileError::UnknownFormat);
    };
    mat_from(width, height, layout, &pixels)
}

fn check_size(width: u32, height: u32, max_side_px: u32) -> Result<(), ImageFileError> {
    if width == 0 || height == 0 {
        return Err(ImageFileError::Decode(format!(
            "{width} × {height} px: an empty image"
        )));
    }
    if width > max_side_px || height > max_side_px {
        return Err(ImageFileError::TooLarge {
            width,
            height,
            max_side_px,
        });
    }
    Ok(())
}

type Decoded = (u32, u32, Layout, Vec<u8>);

fn read_png(path: &Path, max_side_px: u32) -> Result<Decoded, ImageFileError> {
    let mut decoder = png::Decoder::new(BufReader::new(File::open(path)?));
    // Palettes, low bit depths and tRNS expanded; 16 bit to 8: one depth for the rest.
    decoder.set_transformations(png::Transformations::normalize_to_color8());
    let mut reader = decoder
        .read_info()
        .map_err(|e| ImageFileError::Decode(format!("PNG header: {e}")))?;
    let (width, height) = (reader.info().width, reader.info().height);
    check_size(width, height, max_side_px)?;
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| ImageFileError::Decode("PNG too large for memory".into()))?;
    let mut buf = vec![0; size];
    let info = reader
        .next_frame(&mut buf)
        .map_err(|e| ImageFileError::Decode(format!("PNG data: {e}")))?;
    let (in_channels, layout) = match info.color_type {
        png::ColorType::Grayscale => (1, Layout::Gray),
        png::ColorType::GrayscaleAlpha => (2, Layout::Bgra),
        png::ColorType::Rgb => (3, Layout::Bgr),
        png::ColorType::Rgba => (4, Layout::Bgra),
        other => {
            return Err(ImageFileError::Decode(format!(
                "unsupported PNG colour type {other:?}"
            )));
        }
    };
    if info.bit_depth != png::BitDepth::Eight {
        return Err(ImageFileError::Decode(format!(
            "PNG at {:?} after expansion",
            info.bit_depth
        )));
    }
    let row_in = width as usize * in_channels;
    let mut out = Vec::with_capacity(width as usize * height as usize * layout.channels());
    for line in buf.chunks(info.line_size).take(height as usize) {
        let line = line
            .get(..row_in)
            .ok_or_else(|| ImageFileError::Decode("PNG row shorter than its width".into()))?;
        match in_channels {
            1 => out.extend_from_slice(line),
            2 => {
                for ga in line.chunks_exact(2) {
                    out.extend_from_slice(&[ga[0], ga[0], ga[0], ga[1]]);
                }
            }
            3 => {
                for rgb in line.chunks_exact(3) {
                    out.extend_from_slice(&[rgb[2], rgb[1], rgb[0]]);
                }
            }
            _ => {
                for rgba in line.chunks_exact(4) {
                    out.extend_from_slice(&[rgba[2], rgba[1], rgba[0], rgba[3]]);
                }
            }
        }
    }
    Ok((width, height, layout, out))
}

fn read_jpeg(path: &Path, max_side_px: u32) -> Result<Decoded, ImageFileError> {
    let mut decoder = jpeg_decoder::Decoder::new(BufReader::new(File::open(path)?));
    decoder
        .read_info()
        .map_err(|e| ImageFileError::Decode(format!("JPEG header: {e}")))?;
    let info = decoder
        .info()
        .ok_or_else(|| ImageFileError::Decode("JPEG without a frame header".into()))?;
    let (width, height) = (u32::from(info.width), u32::from(info.height));
    check_size(width, height, max_side_px)?;
    let data = decoder
        .decode()
        .map_err(|e| ImageFileError::Decode(format!("JPEG data: {e}")))?;
    let pixels = width as usize * height as usize;
    let (layout, out) = match info.pixel_format {
        jpeg_decoder::PixelFormat::L8 => (Layout::Gray, data),
        jpeg_decoder::PixelFormat::RGB24 => (
            Layout::Bgr,
            data.chunks_exact(3)
                .flat_map(|rgb| [rgb[2], rgb[1], rgb[0]])
                .collect(),
        ),
        jpeg_decoder::PixelFormat::L16 => (
            Layout::Gray,
            // jpeg-decoder hands 16-bit samples over in native byte order.
            data.chunks_exact(2)
                .map(|s| (u16::from_ne_bytes([s[0], s[1]]) >> 8) as u8)
                .collect(),
        ),
        jpeg_decoder::PixelFormat::CMYK32 => (
            Layout::Bgr,
            // jpeg-decoder has already undone Adobe's inversion: plain CMYK, so each channel
            // is (255 − C) · (255 − K) / 255.
            data.chunks_exact(4)
                .flat_map(|c| {
                    let k = 255 - u16::from(c[3]);
                    let ch = |v: u8| (((255 - u16::from(v)) * k + 127) / 255) as u8;
                    [ch(c[2]), ch(c[1]), ch(c[0])]
                })
                .collect(),
        ),
    };
    if out.len() != pixels * layout.channels() {
        return Err(ImageFileError::Decode(format!(
            "JPEG decoded to {} B for {width} × {height} px",
            out.len()
        )));
    }
    Ok((width, height, layout, out))
}

/// An owned `Mat` holding a copy of tight 8-bit pixels.
fn mat_from(width: u32, height: u32, layout: Layout, pixels: &[u8]) -> Result<Mat, ImageFileError> {
    let channels = layout.channels();
    if pixels.len() != width as usize * height as usize * channels {
        return Err(ImageFileError::Decode(format!(
            "{} B for {width} × {height} px of {channels} channels",
            pixels.len()
        )));
    }
    let typ = match layout {
        Layout::Gray => core::CV_8UC1,
        Layout::Bgr => core::CV_8UC3,
        Layout::Bgra => core::CV_8UC4,
    };
    // SAFETY: the length was checked above; the view is cloned into an owned Mat before
    // `pixels` can go out of scope.
    let view = cv(
        unsafe {
            Mat::new_rows_cols_with_data_unsafe(
                height as i32,
                width as i32,
                typ,
                pixels.as_ptr() as *mut c_void,
                width as usize * channels,
            )
        },
        "wrapping decoded pixels",
    )?;
    cv(view.try_clone(), "copying decoded pixels")
}

/// Writes an 8-bit gray, BGR or BGRA `Mat` as a PNG. A failure leaves no partial file.
pub fn write_png(path: &Path, mat: &Mat) -> Result<(), ImageFileError> {
    if mat.depth() != core::CV_8U {
        return Err(ImageFileError::Encode(format!(
            "an image of depth {} (8-bit only)",
            mat.depth()
        )));
    }
    let (width, height) = (mat.cols() as u32, mat.rows() as u32);
    let owned;
    let mat = if mat.is_continuous() {
        mat
    } else {
        owned = cv(mat.try_clone(), "copying the image")?;
        &owned
    };
    let bytes = cv(mat.data_bytes(), "reading the image")?;
    let (colour, data): (png::ColorType, std::borrow::Cow<'_, [u8]>) = match mat.channels() {
        1 => (png::ColorType::Grayscale, bytes.into()),
        3 => (
            png::ColorType::Rgb,
            bytes
                .chunks_exact(3)
                .flat_map(|bgr| [bgr[2], bgr[1], bgr[0]])
                .collect::<Vec<u8>>()
                .into(),
        ),
        4 => (
            png::ColorType::Rgba,
            bytes
                .chunks_exact(4)
                .flat_map(|bgra| [bgra[2], bgra[1], bgra[0], bgra[3]])
                .collect::<Vec<u8>>()
                .into(),
        ),
        n => {
            return Err(ImageFileError::Encode(format!(
                "an image of {n} channels (1, 3 or 4)"
            )));
        }
    };
    let result = (|| {
        let file = File::create(path)?;
        let mut encoder = png::Encoder::new(BufWriter::new(file), width, height);
        encoder.set_color(colour);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder
            .write_header()
            .map_err(|e| ImageFileError::Encode(e.to_string()))?;
        writer
            .write_image_data(&data)
            .map_err(|e| ImageFileError::Encode(e.to_string()))?;
        writer
            .finish()
            .map_err(|e| ImageFileError::Encode(e.to_string()))?;
        Ok(())
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(path);
    }
    result
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn bgr_gradient(width: i32, height: i32) -> Mat {
        let mut m =
            Mat::new_rows_cols_with_default(height, width, core::CV_8UC3, core::Scalar::all(0.0))
                .unwrap();
        let row_bytes = width as usize * 3;
        for (i, v) in m.data_bytes_mut().unwrap().iter_mut().enumerate() {
            *v = ((i % row_bytes * 7 + i / row_bytes * 13) % 251) as u8;
        }
        m
    }

    #[test]
    fn png_round_trips_gray_bgr_and_bgra_bit_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let bgr = bgr_gradient(37, 21);
        let mut gray = Mat::default();
        opencv::imgproc::cvt_color_def(&bgr, &mut gray, opencv::imgproc::COLOR_BGR2GRAY).unwrap();
        let mut bgra = Mat::default();
        opencv::imgproc::cvt_color_def(&bgr, &mut bgra, opencv::imgproc::COLOR_BGR2BGRA).unwrap();
        for (name, m) in [("gray", gray), ("bgr", bgr), ("bgra", bgra)] {
            let path = dir.path().join(format!("{name}.png"));
            write_png(&path, &m).unwrap();
            let back = read(&path, 4096).unwrap();
            assert_eq!(back.typ(), m.typ(), "{name}");
            assert_eq!(
                back.data_bytes().unwrap(),
                m.data_bytes().unwrap(),
                "{name}"
            );
        }
    }

    #[test]
    fn size_is_refused_from_the_header_and_garbage_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("wide.png");
        write_png(&path, &bgr_gradient(300, 10)).unwrap();
        let err = read(&path, 256).unwrap_err().to_string();
        assert!(err.contains("300 × 10 px") && err.contains("256"), "{err}");
        let garbage = dir.path().join("garbage.png");
        std::fs::write(&garbage, b"GIF89a not a png").unwrap();
        assert!(matches!(
            read(&garbage, 256),
            Err(ImageFileError::UnknownFormat)
        ));
        let cut = dir.path().join("cut.png");
        let whole = std::fs::read(&path).unwrap();
        std::fs::write(&cut, &whole[..whole.len() / 2]).unwrap();
        assert!(matches!(read(&cut, 4096), Err(ImageFileError::Decode(_))));
        let missing = dir.path().join("missing.png");
        assert!(matches!(read(&missing, 4096), Err(ImageFileError::Io(_))));
    }

    #[test]
    fn cmyk_jpeg_reads_in_its_colours_not_their_negative() {
        // Left half paper white (no ink), right half full cyan: in BGR, 255,255,255 and
        // 255,255,0.
        let dir = tempfile::tempdir().unwrap();
        let (w, h) = (32usize, 16usize);
        let cmyk: Vec<u8> = (0..h)
            .flat_map(|_| {
                (0..w).flat_map(|x| {
                    if x < w / 2 {
                        [0, 0, 0, 0]
                    } else {
                        [255, 0, 0, 0]
                    }
                })
            })
            .collect();
        let mut jpeg = Vec::new();
        jpeg_encoder::Encoder::new(&mut jpeg, 95)
            .encode(&cmyk, w as u16, h as u16, jpeg_encoder::ColorType::Cmyk)
            .unwrap();
        let path = dir.path().join("cmyk.jpg");
        std::fs::write(&path, &jpeg).unwrap();
        let m = read(&path, 4096).unwrap();
        assert_eq!((m.cols(), m.rows(), m.typ()), (32, 16, core::CV_8UC3));
        let bytes = m.data_bytes().unwrap();
        let pixel = |x: usize, y: usize| &bytes[(y * w + x) * 3..(y * w + x) * 3 + 3];
        let close = |a: &[u8], b: [u8; 3]| a.iter().zip(b).all(|(p, q)| p.abs_diff(q) <= 12);
        assert!(
            close(pixel(4, 8), [255, 255, 255]),
            "white: {:?}",
            pixel(4, 8)
        );
        assert!(
            close(pixel(28, 8), [255, 255, 0]),
            "cyan: {:?}",
            pixel(28, 8)
        );
    }

    #[test]
    fn jpeg_reads_as_opencv_would_within_the_codecs_rounding() {
        // The fixture frame, written as JPEG by record's encoder, read here: close to the
        // source (JPEG is lossy), and the right size and layout.
        let dir = tempfile::tempdir().unwrap();
        let (w, h) = (64usize, 48usize);
        let rgb: Vec<u8> = (0..h)
            .flat_map(|y| (0..w).flat_map(move |x| [(x * 3) as u8, (y * 4) as u8, 128]))
            .collect();
        let mut jpeg = Vec::new();
        jpeg_encoder::Encoder::new(&mut jpeg, 95)
            .encode(&rgb, w as u16, h as u16, jpeg_encoder::ColorType::Rgb)
            .unwrap();
        let path = dir.path().join("smooth.jpg");
        std::fs::write(&path, &jpeg).unwrap();
        let m = read(&path, 4096).unwrap();
        assert_eq!((m.cols(), m.rows(), m.typ()), (64, 48, core::CV_8UC3));
        let bytes = m.data_bytes().unwrap();
        let worst = bytes
            .chunks_exact(3)
            .zip(rgb.chunks_exact(3))
            .flat_map(|(bgr, rgb)| {
                [
                    bgr[0].abs_diff(rgb[2]),
                    bgr[1].abs_diff(rgb[1]),
                    bgr[2].abs_diff(rgb[0]),
                ]
            })
            .max()
            .unwrap();
        assert!(worst <= 12, "max error {worst}");
    }
}
