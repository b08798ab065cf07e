//! Offscreen rendering of the eye-in-hand camera (224×224 RGB, as the Switcher consumes it)
//! and of a fixed overview camera, through MuJoCo's renderer on EGL.

use mujoco_rs::prelude::traits::ModelType;
use mujoco_rs::prelude::*;
use mujoco_rs::renderer::MjRenderer;

use crate::scene::{EYE_SIZE, OVERVIEW_SIZE, PEG_GROUP, PROBE_GROUP};
use crate::SimError;

/// An 8-bit RGB image (PNG-encodable with `save` / `write_to`).
pub type RgbImage = image::RgbImage;

/// A renderer looking through one of the model's fixed cameras.
pub(crate) struct CameraView {
    renderer: MjRenderer,
    width: u32,
    height: u32,
}

impl std::fmt::Debug for CameraView {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "CameraView({}×{})", self.width, self.height)
    }
}

impl CameraView {
    /// A renderer of `width`×`height` through the model camera `camera_id`, drawing the
    /// peg's and probe's geom groups too (MuJoCo draws only groups 0–2 by default).
    pub(crate) fn new(
        model: &MjModel,
        camera_id: usize,
        width: usize,
        height: usize,
    ) -> Result<CameraView, SimError> {
        let mut renderer = MjRenderer::builder()
            .width(width as u32)
            .height(height as u32)
            .rgb(true)
            .depth(false)
            .camera(MjvCamera::new_fixed(camera_id))
            .build(model)
            .map_err(|e| SimError::Render(format!("{e}: {e:?}")))?;
        let opts = renderer.opts_mut();
        opts.geomgroup[PEG_GROUP] = 1;
        opts.geomgroup[PROBE_GROUP] = 1;
        Ok(CameraView {
            renderer,
            width: width as u32,
            height: height as u32,
        })
    }

    /// Renders the data's current state.
    pub(crate) fn render<M: ModelType>(
        &mut self,
        data: &mut MjData<M>,
    ) -> Result<RgbImage, SimError> {
        self.renderer
            .sync_data(data)
            .map_err(|e| SimError::Render(e.to_string()))?;
        self.renderer
            .render()
            .map_err(|e| SimError::Render(e.to_string()))?;
        let rgb = self
            .renderer
            .rgb_flat()
            .ok_or_else(|| SimError::Render("RGB rendering is off".into()))?;
        RgbImage::from_raw(self.width, self.height, rgb.to_vec())
            .ok_or_else(|| SimError::Render("RGB buffer of the wrong size".into()))
    }

    /// Shows or hides one geom group in this view.
    pub(crate) fn show_group(&mut self, group: usize, visible: bool) {
        self.renderer.opts_mut().geomgroup[group] = u8::from(visible);
    }
}

/// The two views of a scene.
#[derive(Debug)]
pub(crate) struct Cameras {
    pub(crate) eye: CameraView,
    pub(crate) overview: CameraView,
}

impl Cameras {
    pub(crate) fn new(
        model: &MjModel,
        eye_id: usize,
        overview_id: usize,
    ) -> Result<Cameras, SimError> {
        Ok(Cameras {
            eye: CameraView::new(model, eye_id, EYE_SIZE, EYE_SIZE)?,
            overview: CameraView::new(model, overview_id, OVERVIEW_SIZE.0, OVERVIEW_SIZE.1)?,
        })
    }
}

/// Number of pixels where two images of one size differ.
pub fn differing_pixels(a: &RgbImage, b: &RgbImage) -> usize {
    a.pixels().zip(b.pixels()).filter(|(p, q)| p != q).count()
}

/// A contact sheet: the `tiles` side by side in rows of `per_row` (each scaled to the first
/// tile's height by nearest neighbour), on a dark background with a 4 px gutter.
pub fn contact_sheet(tiles: &[RgbImage], per_row: usize) -> RgbImage {
    let h = tiles.first().map_or(1, |t| t.height());
    let scaled: Vec<RgbImage> = tiles
        .iter()
        .map(|t| {
            let w = (t.width() as u64 * h as u64 / t.height() as u64) as u32;
            RgbImage::from_fn(w, h, |x, y| {
                *t.get_pixel(x * t.width() / w, y * t.height() / h)
            })
        })
        .collect();
    let per_row = per_row.max(1);
    let gutter = 4;
    let rows: Vec<&[RgbImage]> = scaled.chunks(per_row).collect();
    let width = rows
        .iter()
        .map(|r| r.iter().map(|t| t.width() + gutter).sum::<u32>())
        .max()
        .unwrap_or(0)
        + gutter;
    let height = rows.len() as u32 * (h + gutter) + gutter;
    let mut sheet = RgbImage::from_pixel(width, height, image::Rgb([24, 24, 28]));
    for (ri, row) in rows.iter().enumerate() {
        let mut x0 = gutter;
        let y0 = gutter + ri as u32 * (h + gutter);
        for t in *row {
            for (x, y, p) in t.enumerate_pixels() {
                sheet.put_pixel(x0 + x, y0 + y, *p);
            }
            x0 += t.width() + gutter;
        }
    }
    sheet
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn contact_sheet_lays_tiles_out_in_rows() {
        let a = RgbImage::from_pixel(10, 10, image::Rgb([255, 0, 0]));
        let b = RgbImage::from_pixel(20, 20, image::Rgb([0, 255, 0]));
        let sheet = contact_sheet(&[a.clone(), b, a], 2);
        assert_eq!(sheet.dimensions(), (4 + 14 + 14, 4 + 14 + 14));
        assert_eq!(sheet.get_pixel(4, 4), &image::Rgb([255, 0, 0]));
        assert_eq!(sheet.get_pixel(18, 4), &image::Rgb([0, 255, 0]));
        assert_eq!(differing_pixels(&sheet, &sheet), 0);
    }
}
