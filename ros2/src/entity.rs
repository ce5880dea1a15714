//! ROS 2 entities on Zenoh as rmw_zenoh declares them: a publisher or a subscription with
//! its liveliness token, and the attachment (sequence number, time stamp, GID) every
//! published sample carries.

use anyhow::anyhow;
use zenoh::bytes::ZBytes;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::{Session, Wait};

use crate::msgs::RosMessage;
use crate::rmw::{Attachment, EntityKind, NodeId, Reliability, Token, TopicInfo, now_ns};

/// A ROS 2 publisher: its Zenoh publisher, its liveliness token, its GID and its counter.
pub(crate) struct RosPublisher {
    topic: TopicInfo,
    /// Its key expression.
    pub(crate) key: String,
    publisher: Publisher<'static>,
    gid: [u8; 16],
    sequence: i64,
    _token: LivelinessToken,
}

impl RosPublisher {
    /// Declares the publisher of `topic` as entity `eid` of `node`, with its token.
    pub(crate) fn declare(
        session: &Session,
        node: &NodeId,
        eid: u64,
        topic: TopicInfo,
    ) -> anyhow::Result<RosPublisher> {
        let key = topic.key_expr(node.domain);
        let token = Token {
            node: node.clone(),
            eid,
            kind: EntityKind::Publisher,
            topic: Some(topic.clone()),
        };
        // rmw_zenoh: RELIABLE → reliable (Zenoh's default; choosing it is an unstable
        // API), and Drop unless RELIABLE + KEEP_ALL. The bridge's topics are all RELIABLE.
        debug_assert_eq!(topic.qos.reliability, Reliability::Reliable);
        let publisher = session
            .declare_publisher(key.clone())
            .congestion_control(CongestionControl::Drop)
            .wait()
            .map_err(|e| anyhow!("publisher on {key}: {e}"))?;
        let live = session
            .liveliness()
            .declare_token(token.to_string())
            .wait()
            .map_err(|e| anyhow!("liveliness token {token}: {e}"))?;
        Ok(RosPublisher {
            gid: token.gid(),
            topic,
            key,
            publisher,
            sequence: 0,
            _token: live,
        })
    }

    /// The attachment of the next sample.
    fn next_attachment(&mut self) -> Attachment {
        self.sequence += 1;
        Attachment {
            sequence_number: self.sequence,
            source_timestamp: now_ns(),
            gid: self.gid,
        }
    }

    /// Publishes `msg` with its attachment; returns the attachment, or `None` if the put
    /// failed (logged).
    pub(crate) fn put<T: RosMessage>(&mut self, msg: &T) -> Option<Attachment> {
        self.put_cdr(msg.to_cdr().into())
    }

    /// Publishes a message already in CDR (one encoding for two topics of the same type).
    pub(crate) fn put_cdr(&mut self, cdr: ZBytes) -> Option<Attachment> {
        let attachment = self.next_attachment();
        let sent = self
            .publisher
            .put(cdr)
            .attachment(attachment.encode().to_vec())
            .wait();
        match sent {
            Ok(()) => Some(attachment),
            Err(e) => {
                tracing::warn!("publishing on {}: {e}", self.topic.name);
                None
            }
        }
    }
}

/// A ROS 2 subscription to `topic` (entity `eid` of `node`) with its liveliness token:
/// `deliver` gets each payload that carries rmw_zenoh's attachment, or why its sample is
/// refused (rmw_zenoh itself drops samples without one).
pub(crate) fn subscribe_ros(
    session: &Session,
    node: &NodeId,
    eid: u64,
    topic: TopicInfo,
    deliver: impl Fn(Result<Vec<u8>, String>) + Send + Sync + 'static,
) -> anyhow::Result<(Subscriber<()>, LivelinessToken)> {
    let key = topic.key_expr(node.domain);
    let token = Token {
        node: node.clone(),
        eid,
        kind: EntityKind::Subscription,
        topic: Some(topic),
    };
    let sub = session
        .declare_subscriber(key.clone())
        .callback(move |s| {
            let attached = match s.attachment() {
                Some(a) => Attachment::decode(&a.to_bytes()).map_err(|e| e.0),
                None => Err("no attachment (rmw_zenoh drops such samples)".into()),
            };
            deliver(attached.map(|_| s.payload().to_bytes().into_owned()));
        })
        .wait()
        .map_err(|e| anyhow!("subscribing to {key}: {e}"))?;
    let live = session
        .liveliness()
        .declare_token(token.to_string())
        .wait()
        .map_err(|e| anyhow!("liveliness token {token}: {e}"))?;
    Ok((sub, live))
}
