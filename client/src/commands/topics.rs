//! `loopd-client topics BAG`: what a bag holds (topics, types, counts, which ones loopd-client
//! would read), and the topic flags the dataset commands share.

use std::path::PathBuf;

use crate::dataset::bag::select::{self, TopicChoice};
use crate::dataset::bag::{Bag, MessageKind};

/// Which bag topics to read (all detected when not given; see `loopd-client topics`).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct TopicArgs {
    /// Bag image topic (sensor_msgs/Image or CompressedImage).
    #[arg(long)]
    pub image_topic: Option<String>,
    /// Bag camera info topic (sensor_msgs/CameraInfo) giving the calibration.
    #[arg(long)]
    pub camera_info_topic: Option<String>,
    /// Bag pose topic (geometry_msgs/PoseStamped, nav_msgs/Odometry, or a tf topic with
    /// --tf-frames): world_from_camera of the camera's optical frame.
    #[arg(long)]
    pub pose_topic: Option<String>,
    /// `WORLD,CAMERA`: poses from the transforms of /tf (or --pose-topic) and /tf_static
    /// between these two frames.
    #[arg(long, value_parser = parse_frames)]
    pub tf_frames: Option<(String, String)>,
    /// Bag depth topic (sensor_msgs/Image 16UC1 or 32FC1).
    #[arg(long)]
    pub depth_topic: Option<String>,
    /// Units per metre of 16UC1 depth images (REP 118: millimetres = 1000; TUM: 5000).
    #[arg(long, default_value_t = 1000.0)]
    pub depth_units: f32,
    /// Read at most this many frames of the dataset (a live camera, `--dataset /dev/video0`,
    /// stops after them; without it, when the camera stops).
    #[arg(long)]
    pub max_frames: Option<usize>,
}

fn parse_frames(s: &str) -> Result<(String, String), String> {
    match s.split_once(',') {
        Some((a, b)) if !a.trim().is_empty() && !b.trim().is_empty() => {
            Ok((a.trim().to_string(), b.trim().to_string()))
        }
        _ => Err(format!("`{s}`: expected WORLD,CAMERA (two frame names)")),
    }
}

impl TopicArgs {
    /// The topic choice these flags make.
    pub fn choice(&self) -> TopicChoice {
        TopicChoice {
            image: self.image_topic.clone(),
            camera_info: self.camera_info_topic.clone(),
            pose: self.pose_topic.clone(),
            tf_frames: self.tf_frames.clone(),
            depth: self.depth_topic.clone(),
        }
    }
}

/// Arguments of `loopd-client topics`.
#[derive(Debug, Clone, clap::Args)]
pub struct TopicsArgs {
    /// A ROS 1 `.bag`, a rosbag2 folder or its `.db3` / `.mcap`, or an MCAP file.
    pub bag: PathBuf,
    #[command(flatten)]
    pub topics: TopicArgs,
}

/// Runs the command: prints one line per topic, then the topics the dataset commands would use.
pub fn run(args: TopicsArgs) -> anyhow::Result<()> {
    let bag = Bag::open(&args.bag)?;
    println!(
        "{} ({:?}, {} messages)",
        bag.path.display(),
        bag.container,
        bag.entries.len()
    );
    let width = bag
        .topics
        .iter()
        .map(|t| t.name.len())
        .max()
        .unwrap_or(5)
        .max(5);
    println!(
        "{:width$}  {:>8}  {:8}  type",
        "topic", "messages", "encoding"
    );
    for t in &bag.topics {
        let note = match (t.kind, t.encoding) {
            (_, None) => "  (cannot decode this encoding)",
            (MessageKind::Other, _) => "",
            _ => "  *",
        };
        println!(
            "{:width$}  {:>8}  {:8}  {}{note}",
            t.name, t.count, t.encoding_name, t.type_name
        );
    }
    let choice = args.topics.choice();
    println!();
    match select::image_topic(&bag, &choice) {
        Ok(i) => {
            println!("image topic:       {}", bag.topics[i].name);
            match select::camera_info_topic(&bag, &choice, i) {
                Ok(Some(c)) => println!("camera info topic: {}", bag.topics[c].name),
                Ok(None) => println!("camera info topic: none (pass --calib)"),
                Err(e) => println!("camera info topic: {}", e.message),
            }
        }
        Err(e) => println!("image topic:       {}", e.message),
    }
    match select::pose_topic(&bag, &choice) {
        Ok(Some(p)) => println!("pose topic:        {}", bag.topics[p].name),
        Ok(None) => println!("pose topic:        none detected (pass --pose-topic)"),
        Err(e) => println!("pose topic:        {}", e.message),
    }
    match select::depth_topic(&bag, &choice) {
        Ok(d) => println!("depth topic:       {}", bag.topics[d].name),
        Err(e) => println!("depth topic:       {}", e.message),
    }
    Ok(())
}
