use std::ffi::c_void;
use std::marker::PhantomData;

use msgs::PixelFormat;
use opencv::core::{self, Mat};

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
