//! `handover label IMAGES_DIR`: pre-labels for a person to correct in
//! labelImg before the SSD is trained on a lab's own images. The landmarks
//! backend finds the fingertips; each image gets a Pascal VOC XML beside it,
//! byte for byte as labelImg writes one (`voc::Voc`), with
//! `thumb_tip`, `finger_tip` and, when the crop is the configured object
//! box, `object`. An existing XML is never overwritten without `force`: it
//! may hold a person's corrections.

use std::path::{Path, PathBuf};

use crate::config::Config;
use crate::domain::PixelBox;
use crate::voc::{Voc, VocObject};

use super::landmarks::{Crop, LandmarkModel};
use super::{ColorFrame, DetClass, VisionError};

#[derive(Debug, thiserror::Error)]
pub enum LabelError {
    #[error("{}: {message}", path.display())]
    Image { path: PathBuf, message: String },
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    Model(#[from] VisionError),
}

/// How to label.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LabelOptions {
    /// Replace XML files that exist.
    pub force: bool,
    /// Look at the whole image (letterboxed) instead of the crop around the
    /// configured object box; no `object` label then.
    pub whole: bool,
}

/// What one labelling run did.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct LabelSummary {
    pub images: usize,
    pub written: usize,
    /// An XML was there already (kept).
    pub kept: usize,
    /// Written without fingertips: no hand above the presence threshold.
    pub no_hand: usize,
}

/// An 8-bit RGB image read from a PNG or JPEG file.
pub struct RgbImage {
    pub width: u32,
    pub height: u32,
    pub data: Vec<u8>,
}

impl RgbImage {
    pub fn frame(&self) -> ColorFrame<'_> {
        ColorFrame::rgb8(self.width, self.height, &self.data)
    }
}

/// Reads a PNG (8-bit grey, grey+alpha, RGB, RGBA) or a baseline/progressive
/// JPEG (grey or RGB) into RGB.
pub fn read_rgb(path: &Path) -> Result<RgbImage, LabelError> {
    let bad = |message: String| LabelError::Image { path: path.to_path_buf(), message };
    let bytes = std::fs::read(path).map_err(|source| LabelError::Io { path: path.to_path_buf(), source })?;
    if bytes.starts_with(b"\x89PNG") {
        let mut decoder = png::Decoder::new(std::io::Cursor::new(&bytes));
        decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
        let mut reader = decoder.read_info().map_err(|e| bad(format!("PNG: {e}")))?;
        let mut buf = vec![0; reader.output_buffer_size()];
        let info = reader.next_frame(&mut buf).map_err(|e| bad(format!("PNG: {e}")))?;
        let (w, h) = (info.width, info.height);
        let channels = match info.color_type {
            png::ColorType::Grayscale => 1,
            png::ColorType::GrayscaleAlpha => 2,
            png::ColorType::Rgb => 3,
            png::ColorType::Rgba => 4,
            other => return Err(bad(format!("PNG colour type {other:?}"))),
        };
        let pixels = buf[..info.buffer_size()].chunks_exact(channels);
        let data =
            pixels.flat_map(|p| if channels < 3 { [p[0], p[0], p[0]] } else { [p[0], p[1], p[2]] }).collect();
        return Ok(RgbImage { width: w, height: h, data });
    }
    let mut decoder = jpeg_decoder::Decoder::new(std::io::Cursor::new(&bytes));
    let pixels = decoder.decode().map_err(|e| bad(format!("not a PNG, and as JPEG: {e}")))?;
    let info = decoder.info().ok_or_else(|| bad("JPEG without a frame header".into()))?;
    let data = match info.pixel_format {
        jpeg_decoder::PixelFormat::RGB24 => pixels,
        jpeg_decoder::PixelFormat::L8 => pixels.iter().flat_map(|&g| [g, g, g]).collect(),
        other => return Err(bad(format!("JPEG pixel format {other:?} (grey or RGB only)"))),
    };
    Ok(RgbImage { width: u32::from(info.width), height: u32::from(info.height), data })
}

/// The images of `dir` (PNG and JPEG by extension), sorted by name.
pub fn images_in(dir: &Path) -> Result<Vec<PathBuf>, LabelError> {
    let io = |source| LabelError::Io { path: dir.to_path_buf(), source };
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(io)? {
        let path = entry.map_err(io)?.path();
        let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
        if path.is_file() && matches!(ext.as_deref(), Some("png" | "jpg" | "jpeg")) {
            out.push(path);
        }
    }
    out.sort();
    Ok(out)
}

/// VOC's 1-based inclusive pixel box of `b`, clamped to the image; `None`
/// when nothing of it is inside.
fn voc_box(name: &str, b: &PixelBox, width: u32, height: u32) -> Option<VocObject> {
    let clamp = |v: f32, hi: u32| v.round().clamp(0.0, hi as f32 - 1.0) as u32;
    let (x0, y0, x1, y1) =
        (clamp(b.x_min, width), clamp(b.y_min, height), clamp(b.x_max, width), clamp(b.y_max, height));
    (x1 > x0 && y1 > y0).then(|| Voc::object(name, [x0, y0, x1, y1], width, height))
}

/// Labels every image of `dir`; `progress(done, total)` after each.
pub fn label_dir(
    config: &Config,
    base_dir: &Path,
    dir: &Path,
    opts: LabelOptions,
    mut progress: impl FnMut(usize, usize),
) -> Result<LabelSummary, LabelError> {
    let l = &config.vision.landmarks;
    let model_path = if l.model.is_absolute() { l.model.clone() } else { base_dir.join(&l.model) };
    let mut model = LandmarkModel::load(&model_path)?;
    let images = images_in(dir)?;
    let mut summary = LabelSummary { images: images.len(), ..LabelSummary::default() };
    let (cam_w, cam_h) = (config.camera.width, config.camera.height);
    let folder = dir.file_name().and_then(|n| n.to_str()).unwrap_or("").to_string();
    for (i, path) in images.iter().enumerate() {
        let xml_path = path.with_extension("xml");
        if xml_path.exists() && !opts.force {
            summary.kept += 1;
            progress(i + 1, images.len());
            continue;
        }
        let img = read_rgb(path)?;
        let [x0, y0, x1, y1] = l.object_box;
        let (sx, sy) = (img.width as f32 / cam_w as f32, img.height as f32 / cam_h as f32);
        let object = PixelBox { x_min: x0 * sx, y_min: y0 * sy, x_max: x1 * sx, y_max: y1 * sy };
        let crop = if opts.whole {
            Crop::whole(img.width, img.height, l.rotation_deg)
        } else {
            Crop::around(&object, l.crop_scale, l.rotation_deg)
        };
        let hand = model.run(&img.frame(), &crop)?;
        let mut objects = Vec::new();
        if hand.presence >= l.presence_threshold {
            for d in hand.tip_detections() {
                let name = if d.class == DetClass::Thumb { "thumb_tip" } else { "finger_tip" };
                objects.extend(voc_box(name, &d.bbox, img.width, img.height));
            }
        } else {
            summary.no_hand += 1;
        }
        if !opts.whole {
            objects.extend(voc_box("object", &object, img.width, img.height));
        }
        let file_name = path.file_name().and_then(|n| n.to_str()).unwrap_or("").to_string();
        let abs = std::fs::canonicalize(path).unwrap_or_else(|_| path.clone());
        let voc = Voc {
            folder: folder.clone(),
            filename: file_name,
            path: abs.display().to_string(),
            width: img.width,
            height: img.height,
            depth: 3,
            objects,
        };
        // Whole or not at all: a half-written XML would pass for a label.
        let tmp = xml_path.with_extension("xml.tmp");
        std::fs::write(&tmp, voc.to_xml()).map_err(|source| LabelError::Io { path: tmp.clone(), source })?;
        std::fs::rename(&tmp, &xml_path)
            .map_err(|source| LabelError::Io { path: xml_path.clone(), source })?;
        summary.written += 1;
        progress(i + 1, images.len());
    }
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn boxes_are_clamped_to_the_image_and_dropped_when_outside() {
        let b = PixelBox { x_min: -5.0, y_min: 10.2, x_max: 20.0, y_max: 30.0 };
        let o = voc_box("thumb_tip", &b, 100, 50).unwrap();
        assert_eq!(o.bndbox, [1, 11, 21, 31]);
        assert!(o.truncated, "touches the left edge");
        let outside = PixelBox { x_min: 200.0, y_min: 10.0, x_max: 220.0, y_max: 30.0 };
        assert!(voc_box("finger_tip", &outside, 100, 50).is_none());
    }

    #[test]
    fn png_and_jpeg_read_as_rgb_and_other_files_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let rgb: Vec<u8> = (0..4 * 3 * 3).map(|i| (i * 7) as u8).collect();
        let png = dir.path().join("a.png");
        std::fs::write(&png, crate::sim::images::png_rgb(4, 3, &rgb).unwrap()).unwrap();
        let img = read_rgb(&png).unwrap();
        assert_eq!((img.width, img.height, img.data), (4, 3, rgb));
        let junk = dir.path().join("b.jpg");
        std::fs::write(&junk, b"not an image").unwrap();
        let err = read_rgb(&junk).err().unwrap().to_string();
        assert!(err.contains("b.jpg") && err.contains("JPEG"), "{err}");
        std::fs::write(dir.path().join("notes.txt"), "x").unwrap();
        let names: Vec<_> =
            images_in(dir.path()).unwrap().iter().map(|p| p.file_name().unwrap().to_owned()).collect();
        assert_eq!(names, ["a.png", "b.jpg"]);
    }
}
