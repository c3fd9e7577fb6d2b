/// The token layout of one transition: `K` observation dims, `M` action dims, one reward and
/// one reward-to-go ("value"), each discretized into `V` bins. `D = K + M + 2`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layout {
    /// Observation dimensions `K`.
    pub observation_dim: usize,
    /// Action dimensions `M`.
    pub action_dim: usize,
    /// Bins per dimension `V`; the stop token is `V`, so logits have `V + 1` entries.
    pub vocab_size: usize,
}

impl Layout {
    /// Transition dimension `D = K + M + 2`.
    pub fn transition_dim(&self) -> usize {
        self.observation_dim + self.action_dim + 2
    }
    /// Index within a transition of the reward token.
    pub fn reward_index(&self) -> usize {
        self.observation_dim + self.action_dim
    }
    /// Index within a transition of the value (reward-to-go) token.
    pub fn value_index(&self) -> usize {
        self.observation_dim + self.action_dim + 1
    }
    /// The stop token (`V`).
    pub fn stop_token(&self) -> u32 {
        self.vocab_size as u32
    }
}
