//! The rmw_zenoh protocol as plain data, no I/O: the key expression of a topic's samples,
//! the liveliness tokens by which `ros2 node list` / `ros2 topic list` find a node and its
//! publishers and subscriptions, the 33-byte attachment every sample carries, and the GID of
//! an entity. The rules are rmw_zenoh's (its `docs/design.md`, `liveliness_utils.cpp`,
//! `attachment_helpers.cpp`, `qos.cpp`); [`Token::parse`] reads a token back by the same
//! rules, so the tests check what a ROS host would accept.

use std::fmt;

/// First chunk of every liveliness token (a verbatim chunk: `*`/`**` never match it).
pub const ADMIN_SPACE: &str = "@ros2_lv";

/// Size of the attachment: i64 sequence number, i64 source timestamp, the GID's length
/// (one LEB128 byte, 16) and the 16-byte GID.
pub const ATTACHMENT_LEN: usize = 33;

/// Length of a GID (`RMW_GID_STORAGE_SIZE` since Iron).
pub const GID_LEN: usize = 16;

/// `package/msg/Name` → `package::msg::dds_::Name_`, the type chunk of keys and tokens.
pub fn dds_type_name(type_name: &str) -> String {
    match type_name.rsplit_once('/') {
        Some((namespace, name)) => format!("{}::dds_::{name}_", namespace.replace('/', "::")),
        None => format!("{type_name}_"),
    }
}

/// rmw_zenoh's `mangle_name`: every `/` becomes `%`, so a name is one key chunk.
pub fn mangle(name: &str) -> String {
    name.replace('/', "%")
}

/// The inverse of [`mangle`].
pub fn demangle(chunk: &str) -> String {
    chunk.replace('%', "/")
}

/// Why a name, a token or an attachment was refused.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct ProtocolError(pub String);

fn refuse<T>(why: impl Into<String>) -> Result<T, ProtocolError> {
    Err(ProtocolError(why.into()))
}

/// Checks a ROS node name: letters, digits and `_`, not starting with a digit.
pub fn check_node_name(name: &str) -> Result<(), ProtocolError> {
    let mut chars = name.chars();
    match chars.next() {
        Some(c) if c.is_ascii_alphabetic() || c == '_' => {}
        _ => return refuse(format!("node name `{name}` must start with a letter or _")),
    }
    if !chars.all(|c| c.is_ascii_alphanumeric() || c == '_') {
        return refuse(format!(
            "node name `{name}` may hold only letters, digits, _"
        ));
    }
    Ok(())
}

/// Checks a ROS namespace: `/`, or `/`-separated tokens of letters, digits and `_`, with no
/// trailing `/`.
pub fn check_namespace(ns: &str) -> Result<(), ProtocolError> {
    if ns == "/" {
        return Ok(());
    }
    let Some(rest) = ns.strip_prefix('/') else {
        return refuse(format!("namespace `{ns}` must start with /"));
    };
    for part in rest.split('/') {
        if part.is_empty() || part.starts_with(|c: char| c.is_ascii_digit()) {
            return refuse(format!("namespace `{ns}` has an empty or numeric part"));
        }
        if !part.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
            return refuse(format!("namespace `{ns}` may hold only letters, digits, _"));
        }
    }
    Ok(())
}

/// The fully qualified name of the relative topic `name` in namespace `ns`.
pub fn qualify(ns: &str, name: &str) -> String {
    match ns {
        "/" => format!("/{name}"),
        _ => format!("{ns}/{name}"),
    }
}

/// A node as rmw_zenoh names it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NodeId {
    /// `ROS_DOMAIN_ID`.
    pub domain: u32,
    /// The Zenoh session id, as the session prints it.
    pub zid: String,
    /// The node's id in its context.
    pub nid: u64,
    /// Security enclave (`/` without security).
    pub enclave: String,
    /// Namespace, `/` at the root.
    pub namespace: String,
    /// Node name.
    pub name: String,
}

/// The kind of an entity, as its token spells it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EntityKind {
    /// The node itself.
    Node,
    /// A publisher.
    Publisher,
    /// A subscription.
    Subscription,
    /// A service server.
    Service,
    /// A service client.
    Client,
}

impl EntityKind {
    /// The token's kind chunk.
    pub fn code(self) -> &'static str {
        match self {
            EntityKind::Node => "NN",
            EntityKind::Publisher => "MP",
            EntityKind::Subscription => "MS",
            EntityKind::Service => "SS",
            EntityKind::Client => "SC",
        }
    }

    fn from_code(code: &str) -> Option<EntityKind> {
        [
            EntityKind::Node,
            EntityKind::Publisher,
            EntityKind::Subscription,
            EntityKind::Service,
            EntityKind::Client,
        ]
        .into_iter()
        .find(|k| k.code() == code)
    }
}

/// rmw's reliability policy.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reliability {
    /// Every sample arrives (`RELIABLE` = 1).
    Reliable = 1,
    /// Samples may be lost (`BEST_EFFORT` = 2).
    BestEffort = 2,
}

/// rmw's durability policy.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Durability {
    /// Late joiners get the last `depth` samples (`TRANSIENT_LOCAL` = 1).
    TransientLocal = 1,
    /// Only samples after joining (`VOLATILE` = 2).
    Volatile = 2,
}

/// The QoS of an entity, as far as its token carries it. Deadline, lifespan and liveliness
/// lease are always rmw's defaults here (infinite, automatic), so the token leaves them empty.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Qos {
    /// Reliability.
    pub reliability: Reliability,
    /// Durability.
    pub durability: Durability,
    /// History depth (history KEEP_LAST).
    pub depth: u32,
}

/// rmw_zenoh's default QoS (`qos.cpp`): each slot equal to it is left empty in the token.
pub const DEFAULT_QOS: Qos = Qos {
    reliability: Reliability::Reliable,
    durability: Durability::Volatile,
    depth: 42,
};

impl Qos {
    /// `qos_to_keyexpr`: `rel:dur:hist,depth:dl_s,dl_ns:ls_s,ls_ns:liv,lease_s,lease_ns`.
    pub fn to_keyexpr(&self) -> String {
        let slot = |v: u32, default: u32| {
            if v == default {
                String::new()
            } else {
                v.to_string()
            }
        };
        format!(
            "{}:{}:,{}:,:,:,,",
            slot(self.reliability as u32, DEFAULT_QOS.reliability as u32),
            slot(self.durability as u32, DEFAULT_QOS.durability as u32),
            slot(self.depth, DEFAULT_QOS.depth),
        )
    }

    /// `keyexpr_to_qos`: six `:`-separated slots, with 2, 2, 2 and 3 `,`-separated parts in
    /// the history, deadline, lifespan and liveliness slots; empty means the default.
    pub fn parse(s: &str) -> Result<Qos, ProtocolError> {
        let slots: Vec<&str> = s.split(':').collect();
        if slots.len() != 6 {
            return refuse(format!("QoS `{s}` has {} slots, not 6", slots.len()));
        }
        let number = |v: &str, default: u32| -> Result<u32, ProtocolError> {
            if v.is_empty() {
                Ok(default)
            } else {
                v.parse()
                    .map_err(|_| ProtocolError(format!("QoS `{s}`: `{v}` is not a number")))
            }
        };
        let parts = |slot: &str, n: usize| -> Result<Vec<u32>, ProtocolError> {
            let p: Vec<&str> = slot.split(',').collect();
            if p.len() != n {
                return refuse(format!("QoS `{s}`: `{slot}` needs {n} parts"));
            }
            p.iter().map(|v| number(v, 0)).collect()
        };
        let reliability = match number(slots[0], DEFAULT_QOS.reliability as u32)? {
            1 => Reliability::Reliable,
            2 => Reliability::BestEffort,
            r => return refuse(format!("QoS `{s}`: reliability {r}")),
        };
        let durability = match number(slots[1], DEFAULT_QOS.durability as u32)? {
            1 => Durability::TransientLocal,
            2 => Durability::Volatile,
            d => return refuse(format!("QoS `{s}`: durability {d}")),
        };
        let history: Vec<&str> = slots[2].split(',').collect();
        let [kind, depth] = history[..] else {
            return refuse(format!("QoS `{s}`: history `{}` needs 2 parts", slots[2]));
        };
        if number(kind, 1)? != 1 {
            return refuse(format!("QoS `{s}`: only KEEP_LAST history is spoken here"));
        }
        let depth = number(depth, DEFAULT_QOS.depth)?;
        parts(slots[3], 2)?;
        parts(slots[4], 2)?;
        parts(slots[5], 3)?;
        Ok(Qos {
            reliability,
            durability,
            depth,
        })
    }
}

/// A topic endpoint of a node: what an entity token names besides the node.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TopicInfo {
    /// Fully qualified topic name, e.g. `/joint_states`.
    pub name: String,
    /// `package/msg/Name`.
    pub type_name: String,
    /// RIHS01 type hash.
    pub type_hash: String,
    /// QoS.
    pub qos: Qos,
}

impl TopicInfo {
    /// The topic of message type `T` named `name` (fully qualified).
    pub fn of<T: crate::msgs::RosMessage>(name: &str, qos: Qos) -> TopicInfo {
        TopicInfo {
            name: name.into(),
            type_name: T::TYPE_NAME.into(),
            type_hash: T::TYPE_HASH.into(),
            qos,
        }
    }

    /// The key expression of its samples: `<domain>/<name>/<dds type>/<hash>`, the name's
    /// outer slashes stripped and the inner ones kept.
    pub fn key_expr(&self, domain: u32) -> String {
        format!(
            "{domain}/{}/{}/{}",
            self.name.trim_matches('/'),
            dds_type_name(&self.type_name),
            self.type_hash
        )
    }
}

/// A liveliness token: the node's own, or one of its entities'.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Token {
    /// The node.
    pub node: NodeId,
    /// The entity's id (the node's id for the node token).
    pub eid: u64,
    /// What it is.
    pub kind: EntityKind,
    /// The topic, for publishers and subscriptions.
    pub topic: Option<TopicInfo>,
}

impl fmt::Display for Token {
    /// `@ros2_lv/<domain>/<zid>/<nid>/<eid>/<kind>/<enclave>/<ns>/<node>[/<topic>/<type>/<hash>/<qos>]`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let n = &self.node;
        write!(
            f,
            "{ADMIN_SPACE}/{}/{}/{}/{}/{}/{}/{}/{}",
            n.domain,
            n.zid,
            n.nid,
            self.eid,
            self.kind.code(),
            mangle(&n.enclave),
            mangle(&n.namespace),
            mangle(&n.name)
        )?;
        if let Some(t) = &self.topic {
            write!(
                f,
                "/{}/{}/{}/{}",
                mangle(&t.name),
                dds_type_name(&t.type_name),
                t.type_hash,
                t.qos.to_keyexpr()
            )?;
        }
        Ok(())
    }
}

impl Token {
    /// The GID rmw_zenoh gives the entity: XXH3-128 (seed 0) of the token's text, low 64
    /// bits then high 64 bits, each little endian (`Entity::Entity` in `liveliness_utils.cpp`).
    pub fn gid(&self) -> [u8; GID_LEN] {
        xxhash_rust::xxh3::xxh3_128(self.to_string().as_bytes()).to_le_bytes()
    }

    /// Reads a token by rmw_zenoh's rules (`Entity::make`): 9 chunks for a node, 13 for a
    /// topic entity, none empty, a known kind, numbers where ids are, a QoS that parses.
    /// The type chunk is kept in its DDS spelling (`pkg::msg::dds_::Name_`).
    pub fn parse(key: &str) -> Result<Token, ProtocolError> {
        let parts: Vec<&str> = key.split('/').collect();
        if parts.iter().any(|p| p.is_empty()) {
            return refuse(format!("token `{key}` has an empty chunk"));
        }
        if parts.len() < 9 || parts[0] != ADMIN_SPACE {
            return refuse(format!(
                "token `{key}` is not under {ADMIN_SPACE} with 9 chunks"
            ));
        }
        let id = |i: usize| -> Result<u64, ProtocolError> {
            parts[i]
                .parse()
                .map_err(|_| ProtocolError(format!("token `{key}`: `{}` is no id", parts[i])))
        };
        let kind = EntityKind::from_code(parts[5])
            .ok_or_else(|| ProtocolError(format!("token `{key}`: kind `{}`", parts[5])))?;
        let node = NodeId {
            domain: u32::try_from(id(1)?)
                .map_err(|_| ProtocolError(format!("token `{key}`: domain")))?,
            zid: parts[2].into(),
            nid: id(3)?,
            enclave: demangle(parts[6]),
            namespace: demangle(parts[7]),
            name: demangle(parts[8]),
        };
        let wanted = if kind == EntityKind::Node { 9 } else { 13 };
        if parts.len() != wanted {
            return refuse(format!(
                "token `{key}` of kind {} has {} chunks, not {wanted}",
                kind.code(),
                parts.len()
            ));
        }
        let topic = match kind {
            EntityKind::Node => None,
            _ => Some(TopicInfo {
                name: demangle(parts[9]),
                type_name: parts[10].into(),
                type_hash: parts[11].into(),
                qos: Qos::parse(parts[12])?,
            }),
        };
        Ok(Token {
            eid: id(4)?,
            node,
            kind,
            topic,
        })
    }
}

/// The attachment of one sample: `(i64, i64, [u8; 16])` as zenoh-ext serialises it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Attachment {
    /// The publisher's counter, from 1.
    pub sequence_number: i64,
    /// Wall-clock time of publication, ns since the UNIX epoch.
    pub source_timestamp: i64,
    /// The publisher's GID.
    pub gid: [u8; GID_LEN],
}

impl Attachment {
    /// The 33 bytes.
    pub fn encode(&self) -> [u8; ATTACHMENT_LEN] {
        let mut out = [0u8; ATTACHMENT_LEN];
        out[..8].copy_from_slice(&self.sequence_number.to_le_bytes());
        out[8..16].copy_from_slice(&self.source_timestamp.to_le_bytes());
        out[16] = GID_LEN as u8; // LEB128 of 16: one byte
        out[17..].copy_from_slice(&self.gid);
        out
    }

    /// Reads 33 bytes (as an rmw_zenoh subscriber does, refusing any other layout).
    pub fn decode(bytes: &[u8]) -> Result<Attachment, ProtocolError> {
        if bytes.len() != ATTACHMENT_LEN || bytes[16] != GID_LEN as u8 {
            return refuse(format!(
                "attachment of {} bytes is not rmw_zenoh's 33-byte (seq, time, gid)",
                bytes.len()
            ));
        }
        let i64_at = |at: usize| {
            let mut b = [0u8; 8];
            b.copy_from_slice(&bytes[at..at + 8]);
            i64::from_le_bytes(b)
        };
        let mut gid = [0u8; GID_LEN];
        gid.copy_from_slice(&bytes[17..]);
        Ok(Attachment {
            sequence_number: i64_at(0),
            source_timestamp: i64_at(8),
            gid,
        })
    }
}

/// Nanoseconds since the UNIX epoch on the system clock (0 if the clock is before it).
pub fn now_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| i64::try_from(d.as_nanos()).unwrap_or(i64::MAX))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::{JointState, RosMessage, StringMsg, TfMessage};

    const ZID: &str = "aac3178e146ba6f1fc6e6a4085e77f21";

    fn node(name: &str, namespace: &str) -> NodeId {
        NodeId {
            domain: 0,
            zid: ZID.into(),
            nid: 0,
            enclave: "/".into(),
            namespace: namespace.into(),
            name: name.into(),
        }
    }

    #[test]
    fn keys_follow_rmw_zenoh_design() {
        let qos = DEFAULT_QOS;
        let js = TopicInfo::of::<JointState>("/joint_states", qos);
        assert_eq!(
            js.key_expr(0),
            "0/joint_states/sensor_msgs::msg::dds_::JointState_/\
             RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"
        );
        let ns = TopicInfo::of::<TfMessage>(&qualify("/cellA", "tf"), qos);
        assert_eq!(
            ns.key_expr(7),
            format!(
                "7/cellA/tf/tf2_msgs::msg::dds_::TFMessage_/{}",
                TfMessage::TYPE_HASH
            )
        );
        assert_eq!(
            dds_type_name(StringMsg::TYPE_NAME),
            "std_msgs::msg::dds_::String_"
        );
    }

    #[test]
    fn the_notes_golden_token_and_gid() {
        let token = Token {
            node: NodeId {
                nid: 0,
                ..node("octotwin_twin", "/")
            },
            eid: 1,
            kind: EntityKind::Publisher,
            topic: Some(TopicInfo::of::<JointState>(
                "/robot_joint_states",
                Qos {
                    reliability: Reliability::BestEffort,
                    durability: Durability::Volatile,
                    depth: 5,
                },
            )),
        };
        let text = token.to_string();
        assert_eq!(
            text,
            "@ros2_lv/0/aac3178e146ba6f1fc6e6a4085e77f21/0/1/MP/%/%/octotwin_twin/\
             %robot_joint_states/sensor_msgs::msg::dds_::JointState_/\
             RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e/2::,5:,:,:,,"
        );
        let hex: String = token.gid().iter().map(|b| format!("{b:02x}")).collect();
        assert_eq!(hex, "e5b6eda6cd362763191b40a93dfcd824");
        let node_token = Token {
            node: node("octotwin_twin", "/"),
            eid: 0,
            kind: EntityKind::Node,
            topic: None,
        };
        assert_eq!(
            node_token.to_string(),
            "@ros2_lv/0/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/octotwin_twin"
        );
    }

    #[test]
    fn qos_strings_match_rmw_zenoh_examples_and_parse_back() {
        let cases = [
            (DEFAULT_QOS, "::,:,:,:,,"),
            (
                Qos {
                    depth: 10,
                    ..DEFAULT_QOS
                },
                "::,10:,:,:,,",
            ),
            (
                Qos {
                    reliability: Reliability::BestEffort,
                    depth: 5,
                    ..DEFAULT_QOS
                },
                "2::,5:,:,:,,",
            ),
            (
                Qos {
                    durability: Durability::TransientLocal,
                    depth: 1,
                    ..DEFAULT_QOS
                },
                ":1:,1:,:,:,,",
            ),
        ];
        for (qos, text) in cases {
            assert_eq!(qos.to_keyexpr(), text);
            assert_eq!(Qos::parse(text), Ok(qos), "{text}");
        }
        for bad in [
            "",
            "::,:,:,:",
            "3::,:,:,:,,",
            "::,x:,:,:,,",
            "::2,:,:,:,,",
            "::,:,,:,:,,",
        ] {
            assert!(Qos::parse(bad).is_err(), "{bad:?} accepted");
        }
    }

    #[test]
    fn every_token_parses_back_and_gids_are_unique() {
        let n = node("octotwin_ros2", "/cellA");
        let topics = [
            TopicInfo::of::<JointState>("/cellA/joint_states", DEFAULT_QOS),
            TopicInfo::of::<TfMessage>("/cellA/tf", DEFAULT_QOS),
            TopicInfo::of::<StringMsg>("/cellA/robot_description", DEFAULT_QOS),
        ];
        let mut tokens = vec![Token {
            node: n.clone(),
            eid: 0,
            kind: EntityKind::Node,
            topic: None,
        }];
        for (i, t) in topics.into_iter().enumerate() {
            tokens.push(Token {
                node: n.clone(),
                eid: i as u64 + 1,
                kind: EntityKind::Publisher,
                topic: Some(t),
            });
        }
        let mut gids = Vec::new();
        for token in &tokens {
            let text = token.to_string();
            let back = Token::parse(&text).unwrap();
            assert_eq!(back.node, token.node, "{text}");
            assert_eq!((back.eid, back.kind), (token.eid, token.kind));
            let (got, want) = (back.topic.as_ref(), token.topic.as_ref());
            assert_eq!(got.map(|t| &t.name), want.map(|t| &t.name));
            assert_eq!(
                got.map(|t| t.type_name.clone()),
                want.map(|t| dds_type_name(&t.type_name))
            );
            assert_eq!(got.map(|t| t.qos), want.map(|t| t.qos));
            assert_eq!(token.gid(), token.gid(), "constant");
            gids.push(token.gid());
        }
        gids.sort();
        gids.dedup();
        assert_eq!(gids.len(), tokens.len(), "unique");
    }

    #[test]
    fn malformed_tokens_and_names_are_refused() {
        let good = "@ros2_lv/0/z/0/0/NN/%/%/n";
        assert!(Token::parse(good).is_ok());
        for bad in [
            "@ros2_lv/0/z/0/0/NN/%/%",
            "@ros2_lv/0/z/0/0/NN/%/%/n/extra",
            "@ros2_lv/0/z/0/0/XX/%/%/n",
            "@ros2_lv/0/z/a/0/NN/%/%/n",
            "@ros2_lv/0/z//0/NN/%/%/n",
            "other/0/z/0/0/NN/%/%/n",
            "@ros2_lv/0/z/0/1/MP/%/%/n/%t/T_/RIHS01_x",
            "@ros2_lv/0/z/0/1/MP/%/%/n/%t/T_/RIHS01_x/bad",
        ] {
            assert!(Token::parse(bad).is_err(), "{bad} accepted");
        }
        for ok in ["octotwin_ros2", "_n", "a1"] {
            check_node_name(ok).unwrap();
        }
        for bad in ["", "1a", "a-b", "a/b"] {
            assert!(check_node_name(bad).is_err(), "{bad:?}");
        }
        for ok in ["/", "/cellA", "/a/b_2"] {
            check_namespace(ok).unwrap();
        }
        for bad in ["", "a", "/a/", "//", "/a b", "/1a"] {
            assert!(check_namespace(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn attachment_matches_the_golden_bytes_and_refuses_other_layouts() {
        let gid = [
            0xe5, 0xb6, 0xed, 0xa6, 0xcd, 0x36, 0x27, 0x63, 0x19, 0x1b, 0x40, 0xa9, 0x3d, 0xfc,
            0xd8, 0x24,
        ];
        let a = Attachment {
            sequence_number: 1,
            source_timestamp: 1_700_000_000_500_000_000,
            gid,
        };
        let hex: String = a.encode().iter().map(|b| format!("{b:02x}")).collect();
        assert_eq!(
            hex,
            concat!(
                "0100000000000000",                 // sequence number 1
                "0065f753fe9c9717",                 // 1700000000.5 s in ns
                "10",                               // LEB128 length 16
                "e5b6eda6cd362763191b40a93dfcd824", // GID
            )
        );
        assert_eq!(Attachment::decode(&a.encode()), Ok(a));
        assert!(Attachment::decode(&a.encode()[..32]).is_err());
        let mut wrong = a.encode();
        wrong[16] = 15;
        assert!(Attachment::decode(&wrong).is_err());
    }
}
