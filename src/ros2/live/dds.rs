//! The DDS side of the live node, on RustDDS through `ros2-client`: the ROS 2 environment
//! (`ROS_DOMAIN_ID`, `ROS_AUTOMATIC_DISCOVERY_RANGE`, `ROS_LOCALHOST_ONLY`), topic names, QoS, and
//! readers and writers that hand over whole CDR messages, so that the messages are decoded and
//! encoded by [`crate::ros2::msgs`] as in bags, with the same checks.

use ros2_client::dds::rustdds::{
    self, DomainParticipant, DomainParticipantBuilder, QosPolicies, RepresentationIdentifier, TopicKind, bytes::Bytes,
    no_key,
};
use ros2_client::qos::{Durability, History, QosProfile, Reliability, WhenFull};
use std::convert::Infallible;
use std::net::{IpAddr, Ipv4Addr};

/// A whole CDR message: the 4-byte encapsulation header (`00 01` little-endian or `00 00`
/// big-endian, two option bytes), then the fields, as [`crate::ros2::cdr::CdrReader`] reads it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawMsg(pub Vec<u8>);

/// Reads samples as [`RawMsg`] (plain CDR, XCDR1, either byte order, as rmw_cyclonedds and
/// rmw_fastrtps send them); other representations (XCDR2) are refused by RustDDS with a read error.
pub struct RawAdapter;

const CDR: [RepresentationIdentifier; 2] = [RepresentationIdentifier::CDR_LE, RepresentationIdentifier::CDR_BE];

impl no_key::DeserializerAdapter<RawMsg> for RawAdapter {
    type Error = Infallible;
    type Decoded = RawMsg;

    fn supported_encodings() -> &'static [RepresentationIdentifier] {
        &CDR
    }

    fn transform_decoded(decoded: RawMsg) -> RawMsg {
        decoded
    }
}

impl no_key::DefaultDecoder<RawMsg> for RawAdapter {
    type Decoder = RawDecoder;
    const DECODER: RawDecoder = RawDecoder;
}

/// The decoder of [`RawAdapter`]: puts the encapsulation header back before the payload (one copy).
#[derive(Debug, Clone, Copy)]
pub struct RawDecoder;

impl<'de> no_key::Decode<'de, RawMsg> for RawDecoder {
    type Error = Infallible;

    fn decode_bytes(self, input: &'de [u8], encoding: RepresentationIdentifier) -> Result<RawMsg, Infallible> {
        let mut v = Vec::with_capacity(input.len() + 4);
        v.extend_from_slice(&encoding.to_bytes());
        v.extend_from_slice(&[0, 0]);
        v.extend_from_slice(input);
        Ok(RawMsg(v))
    }
}

/// Writes [`RawMsg`]s made by [`crate::ros2::cdr::CdrWriter::new`]`(true)` (little-endian).
pub struct RawOutAdapter;

impl no_key::SerializerAdapter<RawMsg> for RawOutAdapter {
    type Error = Infallible;

    fn output_encoding() -> RepresentationIdentifier {
        RepresentationIdentifier::CDR_LE
    }

    fn to_bytes(value: &RawMsg) -> Result<Bytes, Infallible> {
        Ok(Bytes::copy_from_slice(value.0.get(4..).unwrap_or_default()))
    }
}

/// A reader of whole messages.
pub type RawReader = no_key::SimpleDataReader<RawMsg, RawAdapter>;
/// A writer of whole messages.
pub type RawWriter = no_key::DataWriter<RawMsg, RawOutAdapter>;

/// Discovery settings from the ROS 2 environment variables.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RosEnv {
    /// `ROS_DOMAIN_ID` (default 0).
    pub domain_id: u16,
    /// Discovery and traffic on 127.0.0.1 only: `ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST` (Jazzy and
    /// later) or `ROS_LOCALHOST_ONLY=1` (Humble; ignored when the range is set).
    pub localhost_only: bool,
}

impl RosEnv {
    /// From the process's environment.
    pub fn from_env() -> Result<Self, String> {
        let var = |n: &str| std::env::var(n).ok();
        Self::from_vars(
            var("ROS_DOMAIN_ID").as_deref(),
            var("ROS_AUTOMATIC_DISCOVERY_RANGE").as_deref(),
            var("ROS_LOCALHOST_ONLY").as_deref(),
        )
    }

    /// From the values of `ROS_DOMAIN_ID`, `ROS_AUTOMATIC_DISCOVERY_RANGE` and `ROS_LOCALHOST_ONLY`.
    pub fn from_vars(domain: Option<&str>, range: Option<&str>, localhost: Option<&str>) -> Result<Self, String> {
        let domain_id =
            match domain.map(str::trim).filter(|s| !s.is_empty()) {
                None => 0,
                Some(s) => s.parse::<u16>().ok().filter(|&d| d <= 232).ok_or_else(|| {
                    format!("ROS_DOMAIN_ID={s}: expected a domain id 0..=232 (ROS 2 recommends 0..=101)")
                })?,
            };
        let localhost_only = match range.map(str::trim).filter(|s| !s.is_empty()) {
            // OFF (no discovery beyond this process's host) is the nearest RustDDS can do.
            Some("LOCALHOST") | Some("OFF") => true,
            Some("SUBNET") | Some("SYSTEM_DEFAULT") => false,
            Some(s) => {
                return Err(format!(
                    "ROS_AUTOMATIC_DISCOVERY_RANGE={s}: expected LOCALHOST, SUBNET, OFF or SYSTEM_DEFAULT"
                ));
            }
            None => localhost.map(str::trim) == Some("1"),
        };
        Ok(RosEnv { domain_id, localhost_only })
    }

    /// A DDS participant with these settings.
    pub fn participant(&self) -> Result<DomainParticipant, String> {
        let mut b = DomainParticipantBuilder::new(self.domain_id);
        if self.localhost_only {
            b = b.with_only_networks([IpAddr::V4(Ipv4Addr::LOCALHOST)]);
        }
        b.build().map_err(|e| format!("DDS participant on domain {}: {e}", self.domain_id))
    }
}

/// The full name of `name` under `namespace` (ROS rules: an absolute name stays, a relative one is
/// prefixed), checked: `flag` names the option in errors.
pub fn resolve(namespace: &str, name: &str, flag: &str) -> Result<String, String> {
    let ns = namespace.trim_end_matches('/');
    if !ns.is_empty() && !ns.starts_with('/') {
        return Err(format!("--namespace {namespace}: expected an absolute namespace such as /robot1"));
    }
    let full = if name.starts_with('/') { name.to_string() } else { format!("{ns}/{name}") };
    let ok = full.len() > 1
        && !full.ends_with('/')
        && !full.contains("//")
        && full.split('/').skip(1).all(|t| t.starts_with(|c: char| c.is_ascii_alphabetic() || c == '_'))
        && full.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '/');
    if !ok {
        return Err(format!(
            "{flag} {name}: not a ROS topic name (letters, digits, _ and /; each part starts with a letter or _)"
        ));
    }
    Ok(full)
}

/// The DDS type name of a ROS 2 message type (`sensor_msgs::msg::dds_::Image_`).
pub fn dds_type(package: &str, name: &str) -> String {
    format!("{package}::msg::dds_::{name}_")
}

/// QoS of the inputs: the sensor-data profile (best effort, keep last 5, volatile), which takes both
/// reliable and best-effort publishers, or reliable for drivers that need it.
pub fn input_qos(reliable: bool) -> QosPolicies {
    let p = QosProfile::subscription_default().history(History::KeepLast { depth: 5 }).durability(Durability::Volatile);
    let p = if reliable { p.reliability(Reliability::Reliable { when_full: WhenFull::DEFAULT }) } else { p };
    QosPolicies::from(&p)
}

/// QoS of the outputs: reliable, keep last 10, volatile (ROS 2's default profile).
pub fn output_qos() -> QosPolicies {
    let p = QosProfile::publisher_default().history(History::KeepLast { depth: 10 }).durability(Durability::Volatile);
    QosPolicies::from(&p)
}

/// A topic of `dp` for the ROS topic `full` (`rt` prefix) of type `package/msg/name`.
pub fn topic(
    dp: &DomainParticipant,
    full: &str,
    package: &str,
    name: &str,
    qos: &QosPolicies,
) -> Result<rustdds::Topic, String> {
    dp.create_topic(format!("rt{full}"), dds_type(package, name), qos, TopicKind::NoKey)
        .map_err(|e| format!("DDS topic {full}: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use ros2_client::dds::rustdds::no_key::{Decode, SerializerAdapter};

    #[test]
    fn environment_and_names() {
        assert_eq!(RosEnv::from_vars(None, None, None).unwrap(), RosEnv { domain_id: 0, localhost_only: false });
        assert_eq!(
            RosEnv::from_vars(Some("42"), None, Some("1")).unwrap(),
            RosEnv { domain_id: 42, localhost_only: true }
        );
        let e = RosEnv::from_vars(Some("300"), None, None).unwrap_err();
        assert!(e.contains("ROS_DOMAIN_ID=300"), "{e}");
        assert!(RosEnv::from_vars(None, Some("LOCALHOST"), Some("0")).unwrap().localhost_only);
        assert!(!RosEnv::from_vars(None, Some("SUBNET"), Some("1")).unwrap().localhost_only, "the range wins");
        assert!(RosEnv::from_vars(None, Some("lan"), None).is_err());
        assert_eq!(resolve("", "citrus_loc/detections", "--x").unwrap(), "/citrus_loc/detections");
        assert_eq!(resolve("/robot1/", "citrus_loc/markers", "--x").unwrap(), "/robot1/citrus_loc/markers");
        assert_eq!(resolve("/robot1", "/zed/rgb", "--x").unwrap(), "/zed/rgb");
        for bad in ["a//b", "/a/", "a b", "/1a"] {
            assert!(resolve("", bad, "--rgb-topic").unwrap_err().contains("--rgb-topic"), "{bad}");
        }
        assert!(resolve("robot", "a", "--x").is_err());
        assert_eq!(dds_type("sensor_msgs", "Image"), "sensor_msgs::msg::dds_::Image_");
    }

    #[test]
    fn raw_messages_keep_their_bytes() {
        let m = RawDecoder.decode_bytes(&[7, 8, 9], RepresentationIdentifier::CDR_LE).unwrap();
        assert_eq!(m.0, vec![0, 1, 0, 0, 7, 8, 9]);
        let m = RawDecoder.decode_bytes(&[7], RepresentationIdentifier::CDR_BE).unwrap();
        assert_eq!(m.0, vec![0, 0, 0, 0, 7]);
        assert_eq!(&RawOutAdapter::to_bytes(&RawMsg(vec![0, 1, 0, 0, 5, 6])).unwrap()[..], &[5, 6]);
    }
}
