//! A ROS 2 robot's own sensors as dmloc's source (`source.kind = "ros2"`): camera-ingest
//! subscribes to `ros2.image_topic` and `ros2.odom_topic` through this, and publishes
//! what it reads on the iceoryx2 topics like any other source.

use crate::convert::{self, OdometryReading};
use crate::dds::{self, IMAGE, ODOMETRY};
use crate::msgs::{Image, NavOdometry};
use anyhow::{Context as _, Result};
use dmloc_config::Config;
use ros2_client::{Context, Node, Subscription};

/// The DDS subscriptions of the source.
pub struct Sensors {
    _context: Context,
    _node: Node,
    odometry: Option<Subscription<NavOdometry>>,
    image: Subscription<Image>,
    odom_frame: String,
    base_frame: String,
    width: u32,
    height: u32,
}

/// What one read gave: a reading, or a message refused with the reason (the caller
/// logs it and goes on).
pub type Read<T> = Option<Result<T, String>>;

impl Sensors {
    /// Joins `ros2.domain_id` and subscribes to the image (required) and the odometry
    /// (`""`: a vehicle without odometry) topics.
    pub fn open(cfg: &Config) -> Result<Self> {
        let r = &cfg.ros2;
        let (context, mut node) = dds::join(r)?;
        let image_topic = dds::topic(
            &node,
            "ros2.image_topic",
            &r.image_topic,
            IMAGE,
            &r.sensor_qos,
        )?
        .context("ros2.image_topic is required when source.kind = \"ros2\"")?;
        let image = node
            .create_subscription(&image_topic, None)
            .with_context(|| format!("ros2.image_topic {}", r.image_topic))?;
        let odometry = dds::topic(
            &node,
            "ros2.odom_topic",
            &r.odom_topic,
            ODOMETRY,
            &r.sensor_qos,
        )?
        .map(|t| node.create_subscription(&t, None))
        .transpose()
        .with_context(|| format!("ros2.odom_topic {}", r.odom_topic))?;
        let [width, height] = cfg.source.frame_size;
        Ok(Self {
            _context: context,
            _node: node,
            odometry,
            image,
            odom_frame: r.odom_frame.clone(),
            base_frame: r.base_frame.clone(),
            width,
            height,
        })
    }

    /// The next odometry message, as a reading.
    pub fn next_odometry(&self) -> Read<OdometryReading> {
        let sub = self.odometry.as_ref()?;
        match sub.take() {
            Ok(Some((m, _))) => Some(convert::odometry_reading(
                &m,
                &self.odom_frame,
                &self.base_frame,
            )),
            Ok(None) => None,
            Err(e) => Some(Err(format!("unreadable odometry: {e:?}"))),
        }
    }

    /// The next image, converted into `out` (packed RGB8 of `source.frame_size`); its
    /// stamp, ns.
    pub fn next_image(&self, out: &mut [u8]) -> Read<u64> {
        match self.image.take() {
            Ok(Some((m, _))) => Some(convert::image_rgb8(&m, self.width, self.height, out)),
            Ok(None) => None,
            Err(e) => Some(Err(format!("unreadable image: {e:?}"))),
        }
    }
}
