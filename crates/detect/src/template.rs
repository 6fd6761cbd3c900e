use std::ffi::c_void;
use std::path::{Path, PathBuf};

use opencv::core::{self, Mat, Size};
use opencv::imgproc;
use opencv::prelude::*;

use crate::error::{CvContext, DetectError};
use crate::marker::MarkerPattern;
use crate::pad::render_pad;

/// Largest template side read from a file, px (the detector resizes templates down anyway).
const MAX_TEMPLATE_SIDE_PX: u32 = 16384;

/// The landing pad the detector looks for: a grayscale image of the pad exactly (its borders are
/// the pad's edges) and the pad's physical side length.
#[derive(Debug, Clone)]
pub struct PadTemplate {
    gray: Mat,
    side_m: f64,
    source: String,
}

impl PadTemplate {
    /// The built-in pad rendered at `side_px` pixels (the same pattern `touchdown pad` prints).
    pub fn generated(side_px: u32, side_m: f64) -> Result<Self, DetectError> {
        Self::generated_with_marker(side_px, side_m, None)
    }

    /// The built-in pad with `marker` nested at its centre, as `touchdown pad` prints it.
    pub fn generated_with_marker(
        side_px: u32,
        side_m: f64,
        marker: Option<&MarkerPattern>,
    ) -> Result<Self, DetectError> {
        check_side(side_m, Path::new("<generated>"))?;
        if !(16..=8192).contains(&side_px) {
            return Err(DetectError::Config(format!(
                "generated pad side {side_px} px is outside 16..=8192"
            )));
        }
        let pixels = render_pad(side_px, marker);
        let gray = gray_from_bytes(&pixels, side_px, side_px)?;
        let source = match marker {
            None => format!("generated {side_px} px"),
            Some(m) => format!(
                "generated {side_px} px with marker {} of {}",
                m.spec().id,
                m.spec().dictionary.name()
            ),
        };
        Ok(Self {
            gray,
            side_m,
            source,
        })
    }

    /// A pad from an image file (PNG or JPEG). Colour and alpha are
    /// flattened to gray over white, as the printed pad would look.
    pub fn from_file(path: impl AsRef<Path>, side_m: f64) -> Result<Self, DetectError> {
        let path = path.as_ref();
        check_side(side_m, path)?;
        let err = |reason: String| DetectError::Template {
            path: path.to_path_buf(),
            reason,
        };
        if !path.is_file() {
            return Err(err("no such file".into()));
        }
        let raw =
            crate::image_file::read(path, MAX_TEMPLATE_SIDE_PX).map_err(|e| err(e.to_string()))?;
        let gray = to_gray_over_white(&raw).map_err(|e| err(e.to_string()))?;
        let (w, h) = (gray.cols(), gray.rows());
        if w < 16 || h < 16 {
            return Err(err(format!("{w}x{h} px is too small for a template")));
        }
        Ok(Self {
            gray,
            side_m,
            source: path.display().to_string(),
        })
    }

    /// Physical side length of the pad, metres.
    pub fn side_m(&self) -> f64 {
        self.side_m
    }

    /// Where the template came from, for logs.
    pub fn source(&self) -> &str {
        &self.source
    }

    /// Template size in pixels (width, height).
    pub fn size_px(&self) -> (u32, u32) {
        (self.gray.cols() as u32, self.gray.rows() as u32)
    }

    /// The template resized so that its longer side is `max_side_px` (never enlarged).
    pub(crate) fn resized(&self, max_side_px: u32) -> Result<Mat, DetectError> {
        let (w, h) = (self.gray.cols(), self.gray.rows());
        let longest = w.max(h) as f64;
        if longest <= max_side_px as f64 {
            return Ok(self.gray.clone());
        }
        let scale = max_side_px as f64 / longest;
        let size = Size::new(
            ((w as f64 * scale).round() as i32).max(1),
            ((h as f64 * scale).round() as i32).max(1),
        );
        let mut out = Mat::default();
        imgproc::resize(&self.gray, &mut out, size, 0.0, 0.0, imgproc::INTER_AREA)
            .cv("resizing the template")?;
        Ok(out)
    }

    /// The grayscale template at full resolution.
    pub fn gray(&self) -> &Mat {
        &self.gray
    }

    /// The template's pixels, row major, packed (width × height bytes).
    pub fn gray_bytes(&self) -> Result<Vec<u8>, DetectError> {
        if self.gray.is_continuous() {
            return Ok(self.gray.data_bytes().cv("reading the template")?.to_vec());
        }
        let packed = self.gray.try_clone().cv("copying the template")?;
        Ok(packed.data_bytes().cv("reading the template")?.to_vec())
    }
}

fn check_side(side_m: f64, path: &Path) -> Result<(), DetectError> {
    if side_m.is_finite() && side_m > 0.0 {
        Ok(())
    } else {
        Err(DetectError::Template {
            path: PathBuf::from(path),
            reason: format!("pad side {side_m} m must be a positive length"),
        })
    }
}

/// Copies packed 8-bit gray pixels into an owned `Mat`.
pub(crate) fn gray_from_bytes(pixels: &[u8], width: u32, height: u32) -> Result<Mat, DetectError> {
    if pixels.len() != width as usize * height as usize {
        return Err(DetectError::InvalidFrame(format!(
            "{} B for {width}x{height} gray",
            pixels.len()
        )));
    }
    // SAFETY: the length was checked above; the header is cloned into an owned Mat before
    // `pixels` goes out of scope.
    let view = unsafe {
        Mat::new_rows_cols_with_data_unsafe(
            height as i32,
            width as i32,
            core::CV_8UC1,
            pixels.as_ptr() as *mut c_void,
            width as usize,
        )
    }
    .cv("wrapping gray pixels")?;
    view.try_clone().cv("copying gray pixels")
}

fn to_gray_over_white(raw: &Mat) -> Result<Mat, DetectError> {
    // 16-bit files: scale to 8 bit first so that the rest sees one depth.
    let raw8;
    let raw = if raw.depth() == core::CV_16U {
        let mut m = Mat::default();
        raw.convert_to(&mut m, core::CV_8U, 1.0 / 257.0, 0.0)
            .cv("converting 16-bit to 8-bit")?;
        raw8 = m;
        &raw8
    } else {
        raw
    };
    let mut gray = Mat::default();
    match raw.channels() {
        1 => raw
            .convert_to(&mut gray, core::CV_8U, 1.0, 0.0)
            .cv("converting to 8 bit")?,
        3 => imgproc::cvt_color_def(raw, &mut gray, imgproc::COLOR_BGR2GRAY)
            .cv("converting to gray")?,
        4 => {
            // Transparent parts of a PNG pad are paper: composite over white before graying.
            let mut bgra = Mat::default();
            raw.convert_to(&mut bgra, core::CV_32F, 1.0 / 255.0, 0.0)
                .cv("converting to float")?;
            let mut channels = core::Vector::<Mat>::new();
            core::split(&bgra, &mut channels).cv("splitting channels")?;
            let alpha = channels.get(3).cv("reading alpha")?;
            let mut rgb = core::Vector::<Mat>::new();
            for i in 0..3 {
                let c = channels.get(i).cv("reading channel")?;
                // c·a + (1 − a)
                let mut ca = Mat::default();
                core::multiply_def(&c, &alpha, &mut ca).cv("compositing")?;
                let mut out = Mat::default();
                core::subtract_def(&ca, &alpha, &mut out).cv("compositing")?;
                let mut out2 = Mat::default();
                core::add_def(&out, &core::Scalar::all(1.0), &mut out2).cv("compositing")?;
                rgb.push(out2);
            }
            let mut bgr = Mat::default();
            core::merge(&rgb, &mut bgr).cv("merging channels")?;
            let mut bgr8 = Mat::default();
            bgr.convert_to(&mut bgr8, core::CV_8U, 255.0, 0.0)
                .cv("converting to 8 bit")?;
            imgproc::cvt_color_def(&bgr8, &mut gray, imgproc::COLOR_BGR2GRAY)
                .cv("converting to gray")?;
        }
        n => {
            return Err(DetectError::InvalidFrame(format!(
                "{n} channels; expected 1, 3 or 4"
            )));
        }
    }
    if gray.depth() != core::CV_8U {
        let mut g8 = Mat::default();
        gray.convert_to(&mut g8, core::CV_8U, 1.0, 0.0)
            .cv("converting to 8 bit")?;
        gray = g8;
    }
    Ok(gray)
}
