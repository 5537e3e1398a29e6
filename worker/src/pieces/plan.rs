//! Which missing piece of a blob to request next, and from where: the swarm's policy, with no
//! I/O, so the fetcher and the distribution simulation run the very same choices.
//!
//! - **From peers first, rarest first**: a piece some peer holds is asked of a peer, the pieces
//!   with the fewest holders first (ties spread by the worker's id, so workers do not all chase
//!   the same piece), each from the holder this worker is asking least, with at most
//!   [`PER_PEER_IN_FLIGHT`] requests per peer and [`IN_FLIGHT`] in all.
//! - **From the coordinator what it grants**: the tracker grants each piece to one worker at a
//!   time ([`PiecePlan::want_from_coordinator`] free slots are asked for); the others wait for
//!   it to appear at a peer.
//! - **Never stuck**: a peer that fails (no answer, an error, a piece whose hash is wrong) is
//!   avoided for the rest of the blob, and a piece that no usable peer holds any more goes to
//!   the coordinator; so does everything when the tracker cannot be asked, and the rarest
//!   missing piece whenever nothing has been in flight for [`IDLE_FALLBACK`].

use std::collections::{HashMap, HashSet};
use std::time::{Duration, Instant};
use vcp_proto::v1::LocatePiecesReply;

/// Piece requests of one blob in flight at once, over all sources: a piece's round trips
/// overlap the next pieces' transfers.
pub const IN_FLIGHT: usize = 8;

/// Requests in flight to one peer at once, so one slow peer holds few pieces back.
pub const PER_PEER_IN_FLIGHT: usize = 2;

/// Requests in flight to the coordinator at once (and the most pieces asked of its grants).
pub const COORDINATOR_IN_FLIGHT: usize = 4;

/// How long a worker with nothing in flight waits for a peer to get a piece before taking it
/// from the coordinator anyway (a tracker grant lasts longer; this bounds a worker's wait
/// whatever the tracker says).
pub const IDLE_FALLBACK: Duration = Duration::from_secs(5);

/// One place a piece can come from.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub enum Source {
    /// A worker serving pieces.
    Peer {
        /// Its id at the coordinator.
        worker_id: String,
        /// Where it serves them.
        url: String,
    },
    /// The coordinator's piece service.
    Coordinator,
}

impl Source {
    /// How logs name it.
    pub fn name(&self) -> String {
        match self {
            Source::Peer { worker_id, url } => format!("{worker_id} ({url})"),
            Source::Coordinator => "the coordinator".into(),
        }
    }
}

/// How a request ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Outcome {
    /// The piece arrived intact.
    Stored,
    /// The source did not answer in time, or refused.
    Unavailable,
    /// The bytes did not match the manifest.
    Corrupt,
}

/// The state of one blob's fetch.
pub struct PiecePlan {
    held: Vec<bool>,
    in_flight: HashMap<u32, Source>,
    per_peer: HashMap<String, usize>,
    coordinator_in_flight: usize,
    avoided: HashSet<String>,
    /// The tracker's last word: peers, holders per piece (indices into `peers`), grants.
    /// `None` when it could not be asked.
    located: Option<LocatePiecesReply>,
    me: String,
    spread: u64,
    last_busy: Instant,
}

impl PiecePlan {
    /// A fetch of a blob of `piece_count` pieces that lacks `missing`, by `worker_id`.
    pub fn new(piece_count: u32, missing: &[u32], worker_id: &str, now: Instant) -> Self {
        let mut held = vec![true; piece_count as usize];
        for &index in missing.iter().filter(|&&i| i < piece_count) {
            held[index as usize] = false;
        }
        PiecePlan {
            held,
            in_flight: HashMap::new(),
            per_peer: HashMap::new(),
            coordinator_in_flight: 0,
            avoided: HashSet::new(),
            located: None,
            me: worker_id.to_owned(),
            spread: spread(worker_id),
            last_busy: now,
        }
    }

    /// Every piece is held.
    pub fn is_complete(&self) -> bool {
        self.held.iter().all(|&h| h)
    }

    /// Free request slots at the coordinator: how many pieces to ask the tracker to grant.
    pub fn want_from_coordinator(&self) -> u32 {
        COORDINATOR_IN_FLIGHT.saturating_sub(self.coordinator_in_flight) as u32
    }

    /// The tracker's reply (`None`: it could not be asked). One for another piece count is
    /// not trusted, nor are peer indices past its peer list or the asking worker itself.
    pub fn located(&mut self, reply: Option<LocatePiecesReply>) {
        self.located = reply.map(|mut reply| {
            if reply.pieces.len() != self.held.len() {
                reply.pieces.clear();
            }
            let count = self.held.len() as u32;
            reply.from_coordinator.retain(|&i| i < count);
            reply
        });
    }

    /// Holders of `index` the tracker named that exist and serve (never this worker itself).
    fn named(&self, index: u32) -> Vec<&str> {
        let Some(reply) = &self.located else {
            return Vec::new();
        };
        let Some(holders) = reply.pieces.get(index as usize) else {
            return Vec::new();
        };
        holders
            .peers
            .iter()
            .filter_map(|&p| reply.peers.get(p as usize))
            .filter(|peer| !peer.url.is_empty() && peer.worker_id != self.me)
            .map(|peer| peer.worker_id.as_str())
            .collect()
    }

    /// Usable holders of `index`: named and not avoided.
    fn holders(&self, index: u32) -> Vec<&str> {
        let mut named = self.named(index);
        named.retain(|p| !self.avoided.contains(*p));
        named
    }

    fn url_of(&self, worker_id: &str) -> Option<String> {
        let reply = self.located.as_ref()?;
        let peer = reply.peers.iter().find(|p| p.worker_id == worker_id)?;
        Some(peer.url.clone())
    }

    /// Whether some holder of `index` was named but every one is avoided now.
    fn only_avoided_hold(&self, index: u32) -> bool {
        !self.named(index).is_empty() && self.holders(index).is_empty()
    }

    fn wanted(&self) -> impl Iterator<Item = u32> + '_ {
        (0..self.held.len() as u32)
            .filter(|&i| !self.held[i as usize] && !self.in_flight.contains_key(&i))
    }

    fn tie(&self, index: u32) -> u64 {
        let mixed = self.spread ^ u64::from(index).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        mixed.rotate_left(29).wrapping_mul(0xBF58_476D_1CE4_E5B9)
    }

    /// The requests to send now (each is in flight from here until [`PiecePlan::done`]).
    pub fn next_requests(&mut self, now: Instant) -> Vec<(u32, Source)> {
        let mut chosen = Vec::new();
        // Peers: rarest first.
        let mut from_peers: Vec<(usize, u64, u32)> = self
            .wanted()
            .map(|i| (self.holders(i).len(), self.tie(i), i))
            .filter(|&(holders, _, _)| holders > 0)
            .collect();
        from_peers.sort_unstable();
        for (_, _, index) in from_peers {
            if self.in_flight.len() >= IN_FLIGHT {
                break;
            }
            let peer = self
                .holders(index)
                .into_iter()
                .filter(|p| self.per_peer.get(*p).copied().unwrap_or(0) < PER_PEER_IN_FLIGHT)
                .min_by_key(|p| {
                    let load = self.per_peer.get(*p).copied().unwrap_or(0);
                    (load, spread(p) ^ self.tie(index))
                })
                .map(str::to_owned);
            let Some(worker_id) = peer else { continue };
            let Some(url) = self.url_of(&worker_id) else {
                continue;
            };
            let source = Source::Peer { worker_id, url };
            self.start(index, source.clone());
            chosen.push((index, source));
        }
        // The coordinator: its grants, pieces only avoided peers hold, everything without a
        // tracker, and the rarest piece after an idle wait.
        let idle = self.in_flight.is_empty() && now.duration_since(self.last_busy) >= IDLE_FALLBACK;
        let granted: HashSet<u32> = self
            .located
            .as_ref()
            .map(|r| r.from_coordinator.iter().copied().collect())
            .unwrap_or_default();
        let mut from_coordinator: Vec<(u8, u64, u32)> = self
            .wanted()
            .filter_map(|i| {
                let rank = if self.located.is_none() || granted.contains(&i) {
                    0
                } else if self.only_avoided_hold(i) {
                    1
                } else if idle && self.holders(i).is_empty() {
                    2
                } else {
                    return None;
                };
                Some((rank, self.tie(i), i))
            })
            .collect();
        from_coordinator.sort_unstable();
        for (_, _, index) in from_coordinator {
            if self.coordinator_in_flight >= COORDINATOR_IN_FLIGHT
                || self.in_flight.len() >= IN_FLIGHT
            {
                break;
            }
            self.start(index, Source::Coordinator);
            chosen.push((index, Source::Coordinator));
        }
        if !self.in_flight.is_empty() {
            self.last_busy = now;
        }
        chosen
    }

    fn start(&mut self, index: u32, source: Source) {
        match &source {
            Source::Peer { worker_id, .. } => {
                *self.per_peer.entry(worker_id.clone()).or_default() += 1
            }
            Source::Coordinator => self.coordinator_in_flight += 1,
        }
        self.in_flight.insert(index, source);
    }

    /// A request ended. A failed peer is avoided from now on; the piece is wanted again.
    pub fn done(&mut self, index: u32, outcome: Outcome, now: Instant) {
        let Some(source) = self.in_flight.remove(&index) else {
            return;
        };
        self.last_busy = now;
        match &source {
            Source::Peer { worker_id, .. } => {
                if let Some(load) = self.per_peer.get_mut(worker_id) {
                    *load = load.saturating_sub(1);
                }
                if outcome != Outcome::Stored {
                    self.avoided.insert(worker_id.clone());
                }
            }
            Source::Coordinator => self.coordinator_in_flight -= 1,
        }
        if outcome == Outcome::Stored
            && let Some(held) = self.held.get_mut(index as usize)
        {
            *held = true;
        }
        // A grant used (or failed) is not used again from this reply.
        if let Some(reply) = &mut self.located {
            reply.from_coordinator.retain(|&i| i != index);
        }
    }
}

/// A number from a worker id, to spread workers over pieces and holders.
fn spread(worker_id: &str) -> u64 {
    let hash = blake3::hash(worker_id.as_bytes());
    let mut first = [0; 8];
    first.copy_from_slice(&hash.as_bytes()[..8]);
    u64::from_le_bytes(first)
}

#[cfg(test)]
mod tests {
    use super::*;
    use vcp_proto::PROTOCOL_VERSION;
    use vcp_proto::v1::{Peer, PieceHolders};

    fn reply(peers: &[&str], pieces: Vec<Vec<u32>>, granted: Vec<u32>) -> LocatePiecesReply {
        LocatePiecesReply {
            protocol_version: PROTOCOL_VERSION,
            peers: peers
                .iter()
                .map(|id| Peer {
                    worker_id: (*id).into(),
                    url: format!("http://{id}"),
                })
                .collect(),
            pieces: pieces
                .into_iter()
                .map(|peers| PieceHolders { peers })
                .collect(),
            from_coordinator: granted,
        }
    }

    fn peer_of(source: &Source) -> &str {
        match source {
            Source::Peer { worker_id, .. } => worker_id,
            Source::Coordinator => "coordinator",
        }
    }

    #[test]
    fn rare_pieces_come_from_peers_first_and_the_coordinator_gives_only_its_grants() {
        let now = Instant::now();
        let mut plan = PiecePlan::new(4, &[0, 1, 2, 3], "me", now);
        // Piece 0: a and b; piece 1: b only; piece 2: nobody (granted); piece 3: nobody.
        plan.located(Some(reply(
            &["a", "b"],
            vec![vec![0, 1], vec![1], vec![], vec![]],
            vec![2],
        )));
        let sent = plan.next_requests(now);
        let order: Vec<(u32, &str)> = sent.iter().map(|(i, s)| (*i, peer_of(s))).collect();
        // The rarest peer piece first, each from the holder asked least; then the grant.
        assert_eq!(order, vec![(1, "b"), (0, "a"), (2, "coordinator")]);
        assert!(
            plan.next_requests(now).is_empty(),
            "piece 3 waits for a peer"
        );
        assert_eq!(
            plan.want_from_coordinator(),
            COORDINATOR_IN_FLIGHT as u32 - 1
        );
        for (index, _) in &sent {
            plan.done(*index, Outcome::Stored, now);
        }
        assert!(!plan.is_complete());
        // Nothing in flight for the idle wait: the coordinator gives piece 3 anyway.
        assert!(plan.next_requests(now + IDLE_FALLBACK / 2).is_empty());
        let late = plan.next_requests(now + IDLE_FALLBACK);
        assert_eq!(late, vec![(3, Source::Coordinator)]);
        plan.done(3, Outcome::Stored, now + IDLE_FALLBACK);
        assert!(plan.is_complete());
    }

    #[test]
    fn a_failing_peer_is_avoided_and_its_pieces_go_elsewhere() {
        let now = Instant::now();
        let mut plan = PiecePlan::new(3, &[0, 1, 2], "me", now);
        plan.located(Some(reply(
            &["bad", "good"],
            vec![vec![0], vec![0, 1], vec![0]],
            vec![],
        )));
        let sent = plan.next_requests(now);
        // At most PER_PEER_IN_FLIGHT to one peer: "bad" gets two, "good" the one it shares.
        assert_eq!(sent.len(), 3);
        let to_bad: Vec<u32> = sent
            .iter()
            .filter(|(_, s)| peer_of(s) == "bad")
            .map(|(i, _)| *i)
            .collect();
        assert_eq!(to_bad.len(), PER_PEER_IN_FLIGHT);
        plan.done(to_bad[0], Outcome::Corrupt, now);
        plan.done(to_bad[1], Outcome::Unavailable, now);
        // "bad" is avoided: what only it holds comes from the coordinator at once.
        let mut again = plan.next_requests(now);
        again.sort_by_key(|(i, _)| *i);
        assert_eq!(
            again,
            vec![(0, Source::Coordinator), (2, Source::Coordinator)]
        );
        // A piece "good" failed too goes to the coordinator; "bad" is never asked again.
        plan.done(1, Outcome::Unavailable, now);
        assert_eq!(plan.next_requests(now), vec![(1, Source::Coordinator)]);
    }

    #[test]
    fn without_a_tracker_everything_comes_from_the_coordinator_and_bad_replies_are_ignored() {
        let now = Instant::now();
        let mut plan = PiecePlan::new(6, &[0, 1, 2, 3, 4, 5], "me", now);
        plan.located(None);
        let sent = plan.next_requests(now);
        assert_eq!(sent.len(), COORDINATOR_IN_FLIGHT);
        assert!(sent.iter().all(|(_, s)| *s == Source::Coordinator));
        // A reply for another piece count names no holders; unknown peers and grants past
        // the blob are dropped.
        let mut plan = PiecePlan::new(2, &[0, 1], "me", now);
        plan.located(Some(reply(&["a"], vec![vec![0]], vec![7])));
        assert!(plan.next_requests(now).is_empty());
        let mut plan = PiecePlan::new(2, &[0, 1], "me", now);
        plan.located(Some(reply(&["a", "me"], vec![vec![9, 1], vec![]], vec![1])));
        assert_eq!(plan.next_requests(now), vec![(1, Source::Coordinator)]);
    }
}
