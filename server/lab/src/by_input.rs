//! What the lab keeps once per backbone input: a frame's embeddings, a window's, a set of
//! queries — for each input the heads under evaluation read, and only those.

use seeswitch_switcher::{Input, SwitcherConfig};

/// One value per input, each input once.
pub(crate) struct ByInput<T>(Vec<(Input, T)>);

impl<T> ByInput<T> {
    /// Nothing yet.
    pub(crate) fn new() -> Self {
        ByInput(Vec::new())
    }

    /// Adds the value of `input`.
    pub(crate) fn insert(&mut self, input: Input, value: T) {
        debug_assert!(self.0.iter().all(|(i, _)| *i != input));
        self.0.push((input, value));
    }

    /// The value of `input`, which the caller put in (every input a head reads is).
    pub(crate) fn get(&self, input: Input) -> &T {
        self.0
            .iter()
            .find(|(i, _)| *i == input)
            .map(|(_, v)| v)
            .expect("every input a head reads was put in")
    }

    /// Each input's value, mutably.
    pub(crate) fn iter_mut(&mut self) -> impl Iterator<Item = (Input, &mut T)> {
        self.0.iter_mut().map(|(i, v)| (*i, v))
    }
}

/// The inputs `configs` read, in [`Input::ALL`]'s order, each once.
pub(crate) fn inputs_read<'a>(
    configs: impl Iterator<Item = &'a SwitcherConfig> + Clone,
) -> Vec<Input> {
    Input::ALL
        .into_iter()
        .filter(|i| configs.clone().any(|c| c.input == *i))
        .collect()
}
