//! Schemas and channels of an MCAP file being written, registered on first use: one
//! registry for the recording writer and the MCAP log sink.

use std::collections::{BTreeMap, HashMap};
use std::io::{Seek, Write};

use mcap::records::MessageHeader;

/// A schema as an MCAP file declares it.
pub(crate) struct SchemaDef {
    /// Schema encoding (`ros2msg`).
    pub encoding: &'static str,
    /// Message encoding of its channels (`cdr`).
    pub message_encoding: &'static str,
    /// The definition text.
    pub text: String,
}

/// Why a message could not be written.
#[derive(Debug, thiserror::Error)]
pub(crate) enum ChannelError {
    /// No definition is known for the schema.
    #[error("no definition of schema {0}")]
    NoDefinition(&'static str),
    /// The writer failed.
    #[error(transparent)]
    Mcap(#[from] mcap::McapError),
}

/// The schema and channel ids of one file, and the message sequence number.
#[derive(Default)]
pub(crate) struct ChannelRegistry {
    schemas: HashMap<&'static str, u16>,
    channels: HashMap<String, u16>,
    sequence: u32,
}

impl ChannelRegistry {
    /// The channel of `topic`, adding it (and its schema `schema`, defined by `define`)
    /// on first use.
    fn channel<W: Write + Seek>(
        &mut self,
        writer: &mut mcap::Writer<W>,
        topic: &str,
        schema: &'static str,
        define: impl FnOnce(&'static str) -> Option<SchemaDef>,
    ) -> Result<u16, ChannelError> {
        if let Some(&id) = self.channels.get(topic) {
            return Ok(id);
        }
        let def = define(schema).ok_or(ChannelError::NoDefinition(schema))?;
        let schema_id = match self.schemas.get(schema) {
            Some(&id) => id,
            None => {
                let id = writer.add_schema(schema, def.encoding, def.text.as_bytes())?;
                self.schemas.insert(schema, id);
                id
            }
        };
        let metadata = BTreeMap::from([(QOS_KEY.to_string(), offered_qos_profiles(topic))]);
        let id = writer.add_channel(schema_id, topic, def.message_encoding, &metadata)?;
        self.channels.insert(topic.to_string(), id);
        Ok(id)
    }

    /// Writes one message on `topic`, with log and publish time `stamp_ns`.
    pub(crate) fn write<W: Write + Seek>(
        &mut self,
        writer: &mut mcap::Writer<W>,
        topic: &str,
        schema: &'static str,
        define: impl FnOnce(&'static str) -> Option<SchemaDef>,
        stamp_ns: u64,
        data: &[u8],
    ) -> Result<(), ChannelError> {
        let channel_id = self.channel(writer, topic, schema, define)?;
        self.sequence = self.sequence.wrapping_add(1);
        let header = MessageHeader {
            channel_id,
            sequence: self.sequence,
            log_time: stamp_ns,
            publish_time: stamp_ns,
        };
        writer.write_to_known_channel(&header, data)?;
        Ok(())
    }
}

/// The channel metadata key of the QoS profiles a ROS 2 publisher offered (required by
/// the MCAP ros2 profile).
pub(crate) const QOS_KEY: &str = "offered_qos_profiles";

/// The topic whose QoS is latched (`transient_local`, depth 1), as tf2 publishes it.
pub(crate) const TF_STATIC_TOPIC: &str = "/tf_static";

/// The `offered_qos_profiles` of a channel, the YAML rosbag2 (Jazzy) writes: one
/// profile, reliable, keep-last, automatic liveliness, durations unset (0 = infinite);
/// depth 10 and `volatile` on every topic but [`TF_STATIC_TOPIC`], which is depth 1 and
/// `transient_local` as a latched `tf2_ros::StaticTransformBroadcaster` offers it.
pub(crate) fn offered_qos_profiles(topic: &str) -> String {
    let (depth, durability) = if topic == TF_STATIC_TOPIC {
        (1, "transient_local")
    } else {
        (10, "volatile")
    };
    let zero = "\n    sec: 0\n    nsec: 0";
    format!(
        "- history: keep_last\n  depth: {depth}\n  reliability: reliable\n  durability: {durability}\n  \
         deadline:{zero}\n  lifespan:{zero}\n  liveliness: automatic\n  liveliness_lease_duration:{zero}\n  \
         avoid_ros_namespace_conventions: false"
    )
}

/// The definition of a ROS 2 message type, as the ros2 profile declares it.
pub(crate) fn ros2_schema(name: &'static str) -> Option<SchemaDef> {
    super::super::ros2::definition(name).map(|text| SchemaDef {
        encoding: "ros2msg",
        message_encoding: "cdr",
        text,
    })
}
