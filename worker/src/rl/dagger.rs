//! DAgger's aggregate (`bc.dagger_rows`): rollout states labelled with the scripted
//! demonstrator's action, the latest `capacity` rows kept (a ring; sampling ignores order).

/// Labelled rollout states, raw (unnormalised) observations.
#[derive(Debug, Clone, PartialEq)]
pub struct Relabelled {
    obs: Vec<f32>,
    actions: Vec<f32>,
    obs_dim: usize,
    act_dim: usize,
    capacity: usize,
    /// Row the next push overwrites once full.
    next: usize,
}

impl Relabelled {
    /// An empty aggregate of at most `capacity` rows, its memory reserved (not yet touched):
    /// grown by doubling, the ring was copied whole at every growth, on the rollout's serial
    /// path.
    pub fn new(capacity: usize, obs_dim: usize, act_dim: usize) -> Self {
        Self {
            obs: Vec::with_capacity(capacity * obs_dim),
            actions: Vec::with_capacity(capacity * act_dim),
            obs_dim,
            act_dim,
            capacity,
            next: 0,
        }
    }

    /// Rows held.
    pub fn len(&self) -> usize {
        self.obs.len() / self.obs_dim
    }

    /// True when no row is held.
    pub fn is_empty(&self) -> bool {
        self.obs.is_empty()
    }

    /// Appends `obs.len() / obs_dim` rows, overwriting the oldest once full.
    pub fn push(&mut self, obs: &[f32], actions: &[f32]) {
        let (d, a) = (self.obs_dim, self.act_dim);
        for (o, x) in obs.chunks_exact(d).zip(actions.chunks_exact(a)) {
            if self.len() < self.capacity {
                self.obs.extend_from_slice(o);
                self.actions.extend_from_slice(x);
            } else {
                let r = self.next;
                self.obs[r * d..(r + 1) * d].copy_from_slice(o);
                self.actions[r * a..(r + 1) * a].copy_from_slice(x);
                self.next = (r + 1) % self.capacity;
            }
        }
    }

    /// Observations and actions, row-major, in storage order.
    pub fn rows(&self) -> (&[f32], &[f32]) {
        (&self.obs, &self.actions)
    }

    /// The ring position (saved with a checkpoint so that a resumed run overwrites the same rows).
    pub fn next(&self) -> usize {
        self.next
    }

    /// Restores rows and ring position written from [`Relabelled::rows`] and [`Relabelled::next`].
    pub fn restore(&mut self, obs: Vec<f32>, actions: Vec<f32>, next: usize) {
        self.obs = obs;
        self.actions = actions;
        self.next = next;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_the_latest_rows_once_full() {
        let mut r = Relabelled::new(3, 2, 1);
        r.push(&[0., 0., 1., 1.], &[0., 1.]);
        assert_eq!(r.len(), 2);
        r.push(&[2., 2., 3., 3., 4., 4.], &[2., 3., 4.]);
        assert_eq!(r.len(), 3);
        // Rows 0 and 1 (the oldest) were overwritten by 3 and 4; row 2 stays.
        assert_eq!(r.rows().1, &[3., 4., 2.]);
        assert_eq!(r.rows().0, &[3., 3., 4., 4., 2., 2.]);
        assert_eq!(r.next(), 2);
    }
}
