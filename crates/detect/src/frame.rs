use std::ffi::c_void;
use std::marker::PhantomData;

use msgs::{CameraModel, PixelFormat};
use opencv::core::{self, Mat};
use opencv::imgproc;

use crate::error::{CvContext, DetectError};

/// A camera frame in caller-owned memory: rows of `stride_bytes`, pixels as `format` says.
///
/// Nothing is copied: OpenCV sees the caller's bytes through a borrowed `Mat` header.
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a> {
    data: &'a [u8],
    width_px: u32,
    height_px: u32,
    stride_bytes: usize,
    format: PixelFormat,
}

impl<'a> Frame<'a> {
    /// Wraps `data`, checking that it holds `height_px` rows of `stride_bytes`
    /// (the last row may stop after its last pixel).
    pub fn new(
        data: &'a [u8],
        width_px: u32,
        height_px: u32,
        stride_bytes: usize,
        format: PixelFormat,
    ) -> Result<Self, DetectError> {
        if width_px == 0 || height_px == 0 {
            return Err(DetectError::InvalidFrame(format!(
                "{width_px}x{height_px} has no pixels"
            )));
        }
        if width_px > i32::MAX as u32 / 4 || height_px > i32::MAX as u32 / 4 {
            return Err(DetectError::InvalidFrame(format!(
                "{width_px}x{height_px} is too large"
            )));
        }
        let row_bytes = width_px as usize * format.bytes_per_pixel();
        if stride_bytes < row_bytes {
            return Err(DetectError::InvalidFrame(format!(
                "stride {stride_bytes} B is shorter than a row of {width_px} {format:?} pixels ({row_bytes} B)"
            )));
        }
        let needed = stride_bytes
            .checked_mul(height_px as usize - 1)
            .and_then(|n| n.checked_add(row_bytes))
            .ok_or_else(|| {
                DetectError::InvalidFrame(format!(
                    "stride {stride_bytes} B × {height_px} rows does not fit in memory"
                ))
            })?;
        if data.len() < needed {
            return Err(DetectError::InvalidFrame(format!(
                "{} B given, {width_px}x{height_px} {format:?} with stride {stride_bytes} needs {needed} B",
                data.len()
            )));
        }
        Ok(Self {
            data,
            width_px,
            height_px,
            stride_bytes,
            format,
        })
    }

    /// A tightly packed frame (stride = width × bytes per pixel).
    pub fn packed(
        data: &'a [u8],
        width_px: u32,
        height_px: u32,
        format: PixelFormat,
    ) -> Result<Self, DetectError> {
        Self::new(
            data,
            width_px,
            height_px,
            width_px as usize * format.bytes_per_pixel(),
            format,
        )
    }

    pub fn width_px(&self) -> u32 {
        self.width_px
    }
    pub fn height_px(&self) -> u32 {
        self.height_px
    }
    pub fn stride_bytes(&self) -> usize {
        self.stride_bytes
    }
    pub fn format(&self) -> PixelFormat {
        self.format
    }
    pub fn data(&self) -> &'a [u8] {
        self.data
    }

    /// Refuses a frame of another size than the lens was calibrated at: its distortion holds
    /// for that size only. `None` (an ideal camera) takes any size.
    pub(crate) fn check_lens(&self, lens: Option<&CameraModel>) -> Result<(), DetectError> {
        match lens {
            Some(lens) if (self.width_px, self.height_px) != (lens.width_px, lens.height_px) => {
                Err(DetectError::InvalidFrame(format!(
                    "{}x{} from a {}x{} camera whose lens distorts: its calibration holds for \
                     that size only",
                    self.width_px, self.height_px, lens.width_px, lens.height_px
                )))
            }
            _ => Ok(()),
        }
    }

    /// The frame in gray: the caller's bytes when it is gray already, else converted into
    /// `buffer` (kept between frames: same size, no allocation).
    pub(crate) fn gray<'b>(&self, buffer: &'b mut Mat) -> Result<Gray<'a, 'b>, DetectError> {
        let code = match self.format {
            PixelFormat::Gray8 => return Ok(Gray::Borrowed(self.as_mat()?)),
            PixelFormat::Rgb8 => imgproc::COLOR_RGB2GRAY,
            PixelFormat::Bgr8 => imgproc::COLOR_BGR2GRAY,
        };
        imgproc::cvt_color_def(self.as_mat()?.mat(), buffer, code)
            .cv("converting the frame to gray")?;
        Ok(Gray::Converted(buffer))
    }

    /// A `Mat` header over the caller's bytes, valid for as long as the borrow.
    pub(crate) fn as_mat(&self) -> Result<BorrowedMat<'a>, DetectError> {
        let typ = match self.format {
            PixelFormat::Gray8 => core::CV_8UC1,
            PixelFormat::Rgb8 | PixelFormat::Bgr8 => core::CV_8UC3,
        };
        // SAFETY: `new` checked that `data` covers `height` rows of `stride` bytes with
        // `width` pixels each. OpenCV only reads through this header (it is passed as an input
        // array everywhere), and `BorrowedMat` keeps the borrow of `data` alive.
        let mat = unsafe {
            Mat::new_rows_cols_with_data_unsafe(
                self.height_px as i32,
                self.width_px as i32,
                typ,
                self.data.as_ptr() as *mut c_void,
                self.stride_bytes,
            )
        }
        .cv("wrapping the frame")?;
        Ok(BorrowedMat {
            mat,
            _data: PhantomData,
        })
    }
}

/// A frame's gray image (`Frame::gray`).
pub(crate) enum Gray<'a, 'b> {
    Borrowed(BorrowedMat<'a>),
    Converted(&'b Mat),
}

impl Gray<'_, '_> {
    pub(crate) fn mat(&self) -> &Mat {
        match self {
            Gray::Borrowed(m) => m.mat(),
            Gray::Converted(m) => m,
        }
    }
}

/// A `Mat` that does not own its pixels and must not outlive them.
pub(crate) struct BorrowedMat<'a> {
    mat: Mat,
    _data: PhantomData<&'a [u8]>,
}

impl BorrowedMat<'_> {
    pub(crate) fn mat(&self) -> &Mat {
        &self.mat
    }
}
