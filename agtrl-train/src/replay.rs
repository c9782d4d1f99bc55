//! Episode replay buffer: whole episodes padded to the episode limit with masks, a ring of
//! fixed capacity, uniform sampling without replacement from a caller-seeded RNG.
//!
//! An episode of `len ≤ limit` steps holds `limit + 1` observation slots (slot `len` is the
//! observation after the last step, needed to bootstrap a truncated episode) and `limit`
//! transition slots. Padding slots are zero rows whose allow mask lets each row attend to
//! itself only (so attention over them stays finite) with every action available; the
//! `filled` mask marks the real transitions and the loss ignores the rest.

use crate::model::SplitMix;

/// Errors of the replay buffer.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ReplayError {
    /// A slice handed to an episode has the wrong length.
    #[error("episode {what}: got {got} values, expected {want}")]
    Len {
        /// Which field.
        what: &'static str,
        /// Length given.
        got: usize,
        /// Length expected.
        want: usize,
    },
    /// More steps than the episode limit.
    #[error("episode is full ({limit} steps)")]
    Full {
        /// The limit.
        limit: usize,
    },
    /// Steps and observations recorded out of order.
    #[error("episode: {0}")]
    Order(&'static str),
    /// An unfinished (or empty) episode was pushed.
    #[error("episode is incomplete ({steps} steps, {obs} observations)")]
    Incomplete {
        /// Steps recorded.
        steps: usize,
        /// Observations recorded.
        obs: usize,
    },
    /// Sampling more episodes than stored.
    #[error("cannot sample {want} episodes from a buffer holding {have}")]
    TooFew {
        /// Requested.
        want: usize,
        /// Stored.
        have: usize,
    },
    /// The episode's shape differs from the buffer's.
    #[error("episode shape differs from the buffer's")]
    Shape,
}

/// Shapes of one episode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EpisodeShape {
    /// Agents N.
    pub agents: usize,
    /// Observation rows R.
    pub rows: usize,
    /// Features per row D.
    pub feat: usize,
    /// Actions A.
    pub actions: usize,
    /// Global state size S.
    pub state: usize,
    /// Episode limit L.
    pub limit: usize,
}

impl EpisodeShape {
    /// Bytes one stored episode takes (its vectors' payloads).
    pub fn bytes(&self) -> usize {
        let (n, r, d, a, s, l) = (
            self.agents,
            self.rows,
            self.feat,
            self.actions,
            self.state,
            self.limit,
        );
        (l + 1) * (n * r * d * 4 + n * r * r + n * a + s * 4) + l * (n * 4 + 4 + 2)
    }
}

/// One episode, padded to the limit.
#[derive(Clone, Debug, PartialEq)]
pub struct Episode {
    /// Shapes.
    pub shape: EpisodeShape,
    /// Observation rows `[L+1, N, R, D]`.
    pub rows: Vec<f32>,
    /// Allow masks `[L+1, N, R, R]`.
    pub allow: Vec<bool>,
    /// Available actions `[L+1, N, A]`.
    pub avail: Vec<bool>,
    /// Global state `[L+1, S]`.
    pub state: Vec<f32>,
    /// Actions taken `[L, N]`.
    pub actions: Vec<u32>,
    /// Team reward `[L]`.
    pub reward: Vec<f32>,
    /// The task ended with this step (no bootstrap) `[L]`.
    pub terminated: Vec<bool>,
    /// Real (not padding) transitions `[L]`.
    pub filled: Vec<bool>,
    /// The environment reset seed the episode started from: with [`Self::actions`] it
    /// determines the whole episode (environments are deterministic), which is how a
    /// checkpoint stores the replay buffer.
    pub seed: u64,
    steps: usize,
    obs: usize,
}

impl Episode {
    /// An empty episode (every slot padding).
    pub fn new(shape: EpisodeShape) -> Self {
        let (n, r, d, a, s, l) = (
            shape.agents,
            shape.rows,
            shape.feat,
            shape.actions,
            shape.state,
            shape.limit,
        );
        let mut allow = vec![false; (l + 1) * n * r * r];
        for slot in 0..(l + 1) * n {
            for k in 0..r {
                allow[slot * r * r + k * r + k] = true;
            }
        }
        Episode {
            shape,
            rows: vec![0.0; (l + 1) * n * r * d],
            allow,
            avail: vec![true; (l + 1) * n * a],
            state: vec![0.0; (l + 1) * s],
            actions: vec![0; l * n],
            reward: vec![0.0; l],
            terminated: vec![false; l],
            filled: vec![false; l],
            seed: 0,
            steps: 0,
            obs: 0,
        }
    }

    /// Real steps recorded.
    pub fn len(&self) -> usize {
        self.steps
    }

    /// No step recorded yet.
    pub fn is_empty(&self) -> bool {
        self.steps == 0
    }

    /// Whether the observation after the last step is recorded.
    pub fn is_complete(&self) -> bool {
        self.obs == self.steps + 1
    }

    /// Records the observation at slot `len()` (before the next step, or after the last).
    pub fn record_obs(
        &mut self,
        rows: &[f32],
        allow: &[bool],
        avail: &[bool],
        state: &[f32],
    ) -> Result<(), ReplayError> {
        let sh = self.shape;
        let (n, r, d, a, s) = (sh.agents, sh.rows, sh.feat, sh.actions, sh.state);
        if self.obs != self.steps {
            return Err(ReplayError::Order("two observations without a step"));
        }
        if self.obs > sh.limit {
            return Err(ReplayError::Full { limit: sh.limit });
        }
        check("rows", rows.len(), n * r * d)?;
        check("allow", allow.len(), n * r * r)?;
        check("avail", avail.len(), n * a)?;
        check("state", state.len(), s)?;
        let t = self.obs;
        self.rows[t * n * r * d..(t + 1) * n * r * d].copy_from_slice(rows);
        self.allow[t * n * r * r..(t + 1) * n * r * r].copy_from_slice(allow);
        self.avail[t * n * a..(t + 1) * n * a].copy_from_slice(avail);
        self.state[t * s..(t + 1) * s].copy_from_slice(state);
        self.obs += 1;
        Ok(())
    }

    /// Records the step taken from the last observation.
    pub fn record_step(
        &mut self,
        actions: &[usize],
        reward: f32,
        terminated: bool,
    ) -> Result<(), ReplayError> {
        let n = self.shape.agents;
        if self.obs != self.steps + 1 {
            return Err(ReplayError::Order("a step without its observation"));
        }
        if self.steps >= self.shape.limit {
            return Err(ReplayError::Full {
                limit: self.shape.limit,
            });
        }
        check("actions", actions.len(), n)?;
        let t = self.steps;
        for (dst, &a) in self.actions[t * n..(t + 1) * n].iter_mut().zip(actions) {
            *dst = a as u32;
        }
        self.reward[t] = reward;
        self.terminated[t] = terminated;
        self.filled[t] = true;
        self.steps += 1;
        Ok(())
    }
}

fn check(what: &'static str, got: usize, want: usize) -> Result<(), ReplayError> {
    if got == want {
        Ok(())
    } else {
        Err(ReplayError::Len { what, got, want })
    }
}

/// A ring of at most `capacity` complete episodes (the oldest is overwritten).
#[derive(Clone, Debug)]
pub struct EpisodeBuffer {
    shape: EpisodeShape,
    capacity: usize,
    episodes: Vec<Episode>,
    next: usize,
    pushed: u64,
}

impl EpisodeBuffer {
    /// An empty buffer (episodes are allocated as they arrive).
    pub fn new(shape: EpisodeShape, capacity: usize) -> Self {
        EpisodeBuffer {
            shape,
            capacity: capacity.max(1),
            episodes: Vec::new(),
            next: 0,
            pushed: 0,
        }
    }

    /// Episodes stored.
    pub fn len(&self) -> usize {
        self.episodes.len()
    }

    /// Nothing stored.
    pub fn is_empty(&self) -> bool {
        self.episodes.is_empty()
    }

    /// Capacity in episodes.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Episodes ever pushed.
    pub fn pushed(&self) -> u64 {
        self.pushed
    }

    /// Stores a complete episode of at least one step, overwriting the oldest when full.
    pub fn push(&mut self, ep: Episode) -> Result<(), ReplayError> {
        if ep.shape != self.shape {
            return Err(ReplayError::Shape);
        }
        if !ep.is_complete() || ep.is_empty() {
            return Err(ReplayError::Incomplete {
                steps: ep.steps,
                obs: ep.obs,
            });
        }
        if self.episodes.len() < self.capacity {
            self.episodes.push(ep);
        } else {
            self.episodes[self.next] = ep;
        }
        self.next = (self.next + 1) % self.capacity;
        self.pushed += 1;
        Ok(())
    }

    /// The stored episodes in slot order (slot [`Self::next_slot`] is overwritten next once
    /// the buffer is full).
    pub fn episodes(&self) -> &[Episode] {
        &self.episodes
    }

    /// The slot the next push writes.
    pub fn next_slot(&self) -> usize {
        self.next
    }

    /// Restores a buffer's contents: `episodes` in slot order, the next slot and the count
    /// of episodes ever pushed (what [`Self::episodes`], [`Self::next_slot`] and
    /// [`Self::pushed`] returned when it was saved).
    pub fn restore(
        &mut self,
        episodes: Vec<Episode>,
        next: usize,
        pushed: u64,
    ) -> Result<(), ReplayError> {
        if episodes.len() > self.capacity || next >= self.capacity {
            return Err(ReplayError::Order(
                "restored buffer does not fit its capacity",
            ));
        }
        for ep in &episodes {
            if ep.shape != self.shape {
                return Err(ReplayError::Shape);
            }
            if !ep.is_complete() || ep.is_empty() {
                return Err(ReplayError::Incomplete {
                    steps: ep.steps,
                    obs: ep.obs,
                });
            }
        }
        self.episodes = episodes;
        self.next = next;
        self.pushed = pushed;
        Ok(())
    }

    /// `batch` distinct episodes drawn uniformly (partial Fisher–Yates over the stored
    /// indices with `rng`): the same RNG state and buffer give the same batch.
    pub fn sample(&self, batch: usize, rng: &mut SplitMix) -> Result<Vec<&Episode>, ReplayError> {
        let have = self.episodes.len();
        if batch > have || batch == 0 {
            return Err(ReplayError::TooFew { want: batch, have });
        }
        let mut idx: Vec<usize> = (0..have).collect();
        for i in 0..batch {
            let j = i + (rng.next_u64() % (have - i) as u64) as usize;
            idx.swap(i, j);
        }
        Ok(idx[..batch].iter().map(|&i| &self.episodes[i]).collect())
    }
}
