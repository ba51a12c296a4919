//! The heatmap-inference logic without its ports: which frame to take, what to count,
//! which frames to refuse and what plane header to publish. `main.rs` moves samples
//! between iceoryx2 and this core; the tests here drive it in-process.

use dmloc_heatmap::{HeatmapError, MapFrame, SensorModel};
use dmloc_msgs::{FrameHeader, Header, LikelihoodHeader, PixelFormat};

/// Frame set → likelihood planes: the sensor model, or a stand-in in a unit test.
pub trait PlaneModel {
    /// Side of the square plane, cells.
    fn heatmap_size(&self) -> usize;
    /// The plane for a packed RGB8 image, row-major, `heatmap_size()²` values.
    fn plane(&self, rgb: &[u8], width: usize, height: usize) -> Result<Vec<f32>, HeatmapError>;
    /// The planes for one frame set of packed RGB8 images (`(pixels, width, height)` in
    /// rig order): one per floor the model tells apart, or one. Default: one camera.
    fn planes(&self, views: &[(&[u8], usize, usize)]) -> Result<Vec<Vec<f32>>, HeatmapError> {
        match views {
            [(rgb, w, h)] => Ok(vec![self.plane(rgb, *w, *h)?]),
            _ => Err(HeatmapError::Input(format!(
                "a frame set of {} images, the model takes one",
                views.len()
            ))),
        }
    }
}

impl PlaneModel for SensorModel {
    fn heatmap_size(&self) -> usize {
        SensorModel::heatmap_size(self)
    }

    fn plane(&self, rgb: &[u8], width: usize, height: usize) -> Result<Vec<f32>, HeatmapError> {
        SensorModel::plane(self, rgb, width, height)
    }

    fn planes(&self, views: &[(&[u8], usize, usize)]) -> Result<Vec<Vec<f32>>, HeatmapError> {
        self.floor_planes(views)
    }
}

/// The newest of what a queue holds, and how many older ones were passed over: the
/// model is slower than the camera, so a frame that waited is already stale.
pub fn newest<T>(queue: impl IntoIterator<Item = T>) -> Option<(T, u64)> {
    let mut out: Option<(T, u64)> = None;
    for item in queue {
        let skipped = out.as_ref().map_or(0, |(_, s)| s + 1);
        out = Some((item, skipped));
    }
    out
}

/// What became of a frame.
#[derive(Debug, PartialEq)]
pub enum Outcome {
    /// Publish this plane under this header.
    Publish {
        /// The planes' header: derived from the frame's, with the drop counters and the
        /// plane count.
        header: LikelihoodHeader,
        /// `plane_count × heatmap_size()²` likelihoods, plane after plane.
        plane: Vec<f32>,
    },
    /// The frame is not one the model takes (size, format, layout); counted, not fatal.
    Refused(String),
    /// The model failed on it; counted, not fatal.
    Failed(String),
}

/// The inference node's state between frames.
#[derive(Debug)]
pub struct InferenceNode {
    frame_size: [u32; 2],
    cameras: u32,
    map: MapFrame,
    /// Planes published so far (the next plane's seq).
    pub seq: u64,
    /// Frames not turned into a plane: skipped for a newer one, lost in the queue,
    /// refused or failed.
    pub dropped: u64,
    /// Frames refused as malformed or of the wrong size.
    pub rejected: u64,
    last_frame_seq: Option<u64>,
    packed: Vec<u8>,
}

impl InferenceNode {
    /// A node for frames of `frame_size` (`source.frame_size`) over the map `map`.
    pub fn new(frame_size: [u32; 2], map: MapFrame) -> Self {
        Self {
            frame_size,
            cameras: 1,
            map,
            seq: 0,
            dropped: 0,
            rejected: 0,
            last_frame_seq: None,
            packed: Vec::new(),
        }
    }

    /// The same node for frame sets of `cameras` images (`source.cameras`).
    pub fn with_cameras(mut self, cameras: u32) -> Self {
        self.cameras = cameras;
        self
    }

    /// Takes the newest frame (`skipped` older ones were passed over in the queue).
    /// Frames skipped here and frames lost to the queue's overflow both show up as the
    /// gap in seq since the last frame taken; a restarted source starts again at 0, and
    /// then only `skipped` counts.
    pub fn on_frame(
        &mut self,
        frame: &FrameHeader,
        payload: &[u8],
        skipped: u64,
        model: &impl PlaneModel,
    ) -> Outcome {
        let seq = frame.header.seq;
        self.dropped = self.dropped.saturating_add(match self.last_frame_seq {
            Some(last) if seq > last => seq - last - 1,
            _ => skipped,
        });
        self.last_frame_seq = Some(seq);
        if let Err(why) = self.check(frame, payload.len()) {
            self.dropped = self.dropped.saturating_add(1);
            self.rejected = self.rejected.saturating_add(1);
            return Outcome::Refused(why);
        }
        // Read in place; only a padded stride needs repacking.
        let row = frame.width as usize * 3;
        let rgb: &[u8] = if frame.stride_bytes as usize == row {
            payload
        } else {
            self.packed.clear();
            for r in payload.chunks(frame.stride_bytes as usize) {
                self.packed.extend_from_slice(&r[..row]);
            }
            &self.packed
        };
        let (w, h) = (frame.width as usize, frame.height as usize);
        let views: Vec<(&[u8], usize, usize)> =
            rgb.chunks(row * h).map(|img| (img, w, h)).collect();
        let planes = match model.planes(&views) {
            Ok(p) => p,
            Err(e) => {
                self.dropped = self.dropped.saturating_add(1);
                return Outcome::Failed(e.to_string());
            }
        };
        let plane_count = planes.len() as u32;
        let plane = planes.concat();
        let m = model.heatmap_size();
        let header = LikelihoodHeader {
            header: Header::derived(self.seq, frame.header.stamp_ns, &frame.header),
            width: m as u32,
            height: m as u32,
            origin_x_m: self.map.origin_m[0],
            origin_y_m: self.map.origin_m[1],
            cell_m: self.map.extent_m[0] / m as f64,
            frames_dropped: self.dropped,
            frames_rejected: self.rejected,
            plane_count,
            _pad: 0,
        };
        self.seq = self.seq.saturating_add(1);
        Outcome::Publish { header, plane }
    }

    /// A frame the model cannot take, named for the log.
    fn check(&self, h: &FrameHeader, payload_len: usize) -> Result<(), String> {
        let format = h.validate(payload_len).map_err(|e| e.to_string())?;
        if format != PixelFormat::Rgb8 {
            return Err(format!("pixel format {format:?}, the model takes Rgb8"));
        }
        if h.camera_count != self.cameras {
            return Err(format!(
                "a frame set of {} image(s), the rig is configured with {} (source.cameras)",
                h.camera_count, self.cameras
            ));
        }
        let want = self.frame_size;
        if [h.width, h.height] != want {
            return Err(format!(
                "{} × {} pixels, the camera is configured as {} × {} (source.frame_size)",
                h.width, h.height, want[0], want[1]
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A model whose plane is the image's mean value in every cell, or an error for an
    /// all-black image.
    struct MeanModel;

    impl PlaneModel for MeanModel {
        fn heatmap_size(&self) -> usize {
            2
        }
        fn plane(&self, rgb: &[u8], w: usize, h: usize) -> Result<Vec<f32>, HeatmapError> {
            assert_eq!(rgb.len(), w * h * 3, "the model gets packed rows");
            let mean = rgb.iter().map(|&v| v as f32).sum::<f32>() / rgb.len() as f32;
            if mean == 0.0 {
                return Err(HeatmapError::Input("black".into()));
            }
            Ok(vec![mean; 4])
        }
    }

    fn map() -> MapFrame {
        MapFrame {
            origin_m: [-4.0, 2.0],
            extent_m: [8.0, 8.0],
        }
    }

    fn frame(seq: u64, w: u32, h: u32) -> (FrameHeader, Vec<u8>) {
        let f = FrameHeader::packed(Header::new(seq, 1000 + seq), w, h, PixelFormat::Rgb8, 0);
        (f, vec![7; (w * h * 3) as usize])
    }

    #[test]
    fn the_newest_wins_and_the_rest_are_counted() {
        assert_eq!(newest([1, 2, 3]), Some((3, 2)));
        assert_eq!(newest([5]), Some((5, 0)));
        assert_eq!(newest(Vec::<u8>::new()), None);
    }

    #[test]
    fn a_plane_carries_the_frame_stamp_and_the_map() {
        let mut n = InferenceNode::new([4, 2], map());
        let (f, px) = frame(0, 4, 2);
        let Outcome::Publish { header, plane } = n.on_frame(&f, &px, 0, &MeanModel) else {
            panic!("published nothing");
        };
        assert_eq!(plane, vec![7.0; 4]);
        assert_eq!(header.header.seq, 0);
        assert_eq!(header.header.stamp_ns, 1000);
        assert_eq!(header.header.source_stamp_ns, 1000);
        assert_eq!((header.width, header.cell_m), (2, 4.0));
        assert_eq!((header.origin_x_m, header.origin_y_m), (-4.0, 2.0));
        assert_eq!(n.seq, 1);
    }

    #[test]
    fn gaps_in_seq_count_as_drops_and_a_restarted_source_counts_what_was_skipped() {
        let mut n = InferenceNode::new([4, 2], map());
        for (seq, skipped) in [(0, 0), (1, 0), (5, 3), (9, 0)] {
            let (f, px) = frame(seq, 4, 2);
            n.on_frame(&f, &px, skipped, &MeanModel);
        }
        // 2..=4 and 6..=8 never reached the model.
        assert_eq!(n.dropped, 6);
        // The source restarts at 0: the gap is meaningless, the skipped ones count.
        let (f, px) = frame(0, 4, 2);
        let Outcome::Publish { header, .. } = n.on_frame(&f, &px, 2, &MeanModel) else {
            panic!("published nothing");
        };
        assert_eq!(header.frames_dropped, 8);
        assert_eq!(n.seq, 5);
    }

    #[test]
    fn wrong_size_format_or_layout_is_refused_and_counted() {
        let mut n = InferenceNode::new([4, 2], map());
        let (f, px) = frame(0, 8, 2);
        let Outcome::Refused(why) = n.on_frame(&f, &px, 0, &MeanModel) else {
            panic!("took a frame of the wrong size");
        };
        assert!(why.contains("source.frame_size"), "{why}");
        let gray = FrameHeader::packed(Header::new(1, 1), 4, 2, PixelFormat::Gray8, 0);
        assert!(matches!(
            n.on_frame(&gray, &[0; 8], 0, &MeanModel),
            Outcome::Refused(w) if w.contains("Gray8")
        ));
        let (f, px) = frame(2, 4, 2);
        assert!(matches!(
            n.on_frame(&f, &px[..10], 0, &MeanModel),
            Outcome::Refused(_)
        ));
        assert_eq!((n.rejected, n.dropped, n.seq), (3, 3, 0));
        // And the next good frame goes through with the counters.
        let (f, px) = frame(3, 4, 2);
        let Outcome::Publish { header, .. } = n.on_frame(&f, &px, 0, &MeanModel) else {
            panic!("published nothing");
        };
        assert_eq!((header.frames_rejected, header.frames_dropped), (3, 3));
    }

    /// A two-floor stand-in over a rig: floor f's plane is camera f's mean value.
    struct RigModel;

    impl PlaneModel for RigModel {
        fn heatmap_size(&self) -> usize {
            2
        }
        fn plane(&self, _: &[u8], _: usize, _: usize) -> Result<Vec<f32>, HeatmapError> {
            unreachable!("a rig model takes frame sets")
        }
        fn planes(&self, views: &[(&[u8], usize, usize)]) -> Result<Vec<Vec<f32>>, HeatmapError> {
            Ok(views[..2]
                .iter()
                .map(|(rgb, w, h)| {
                    assert_eq!(rgb.len(), w * h * 3);
                    vec![rgb[0] as f32; 4]
                })
                .collect())
        }
    }

    #[test]
    fn a_frame_set_is_split_into_its_views_and_the_planes_go_back_to_back() {
        let mut n = InferenceNode::new([2, 2], map()).with_cameras(3);
        let f = FrameHeader::packed(Header::new(0, 5), 2, 2, PixelFormat::Rgb8, 0).with_cameras(3);
        let px: Vec<u8> = (0..3u8).flat_map(|k| [10 * (k + 1); 12]).collect();
        let Outcome::Publish { header, plane } = n.on_frame(&f, &px, 0, &RigModel) else {
            panic!("published nothing");
        };
        assert_eq!(header.plane_count, 2);
        assert_eq!(plane, [[10.0f32; 4], [20.0; 4]].concat());
        header.validate(plane.len()).unwrap();
        // One image where the rig has three: refused, naming the key.
        let one = FrameHeader::packed(Header::new(1, 6), 2, 2, PixelFormat::Rgb8, 0);
        let Outcome::Refused(why) = n.on_frame(&one, &px[..12], 0, &RigModel) else {
            panic!("took a single image for a rig's set");
        };
        assert!(why.contains("source.cameras"), "{why}");
        // A set whose payload holds two images of three: the header check refuses it.
        assert!(matches!(
            n.on_frame(&f, &px[..24], 0, &RigModel),
            Outcome::Refused(_)
        ));
    }

    #[test]
    fn padded_rows_are_repacked_and_a_model_failure_is_a_drop() {
        let mut n = InferenceNode::new([2, 2], map());
        let mut f = FrameHeader::packed(Header::new(0, 5), 2, 2, PixelFormat::Rgb8, 0);
        f.stride_bytes = 8;
        // Two rows of 6 bytes of 10, each padded with 2 bytes of 255.
        let px = [
            10, 10, 10, 10, 10, 10, 255, 255, 10, 10, 10, 10, 10, 10, 255, 255,
        ];
        let Outcome::Publish { plane, .. } = n.on_frame(&f, &px, 0, &MeanModel) else {
            panic!("published nothing");
        };
        assert_eq!(plane, vec![10.0; 4], "the padding reached the model");
        let mut f = FrameHeader::packed(Header::new(1, 6), 2, 2, PixelFormat::Rgb8, 0);
        f.stride_bytes = 6;
        assert!(matches!(
            n.on_frame(&f, &[0; 12], 0, &MeanModel),
            Outcome::Failed(_)
        ));
        assert_eq!((n.dropped, n.rejected, n.seq), (1, 0, 1));
    }
}
