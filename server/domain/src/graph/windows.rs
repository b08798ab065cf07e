//! Decision-state (DS) windows: clustering branch offsets into the paper's DS-window datasets.
//!
//! The paper (Sec. "User study dataset configuration") clusters the branching timesteps `t_d`
//! of every task into larger temporal segments by a union of intervals with window length
//! `e = 10`; each resulting window is one DS-window dataset (86 in the user study).
//!
//! # The rule, exactly
//!
//! 1. Each offset `t` gives the base window `[t, t + e]` (inclusive, length `e`).
//! 2. Offsets are sorted ascending (duplicates kept: two skill parts may branch at the same
//!    timestep) and swept left to right, keeping one open window `[start, end]`.
//! 3. The next offset `t` *joins* the open window when its base window overlaps or touches it,
//!    i.e. `t <= end` (touching means `t == end`, as in the authors' `merge_touching=True`),
//!    **and** the grown window would still be at most `3·e` long:
//!    `max(end, t + e) - start <= 3·e`. Joining sets `end = max(end, t + e)`.
//! 4. When `t > end`, the open window is closed and a new one `[t, t + e]` opened.
//! 5. When `t <= end` but joining would make the window longer than `3·e` (the cap), the open
//!    window is closed *at `t - 1`* and a new one `[t, t + e]` opened, so windows never share
//!    a timestep. The closed window still contains all its offsets (they are all `< t`: an
//!    offset equal to a member would not grow the window) and is at most `3·e` long.
//!
//! Every window therefore starts at its first offset, contains its offsets, is at most `3·e`
//! long (`end - start`), and windows are sorted and pairwise disjoint. Two consecutive windows
//! whose base windows overlap or touch exist only where step 5 (the cap) forced the split.
//!
//! The authors' reference code (`cluster_branching_windows`) instead merges without a cap
//! and afterwards cuts any merged window longer than `3·e` into consecutive chunks of `3·e`;
//! those chunks share an endpoint and may hold no offset at all. Both rules agree whenever no
//! merged run is longer than `3·e`, which holds for every task of the user study.
//!
//! Arithmetic saturates at `u32::MAX`: offsets near it give windows clipped there.
#![warn(missing_docs)]

/// One DS window: the inclusive timestep range `[start, end]` and the branch offsets in it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DsWindow {
    /// First timestep of the window: its smallest offset.
    pub start: u32,
    /// Last timestep of the window, inclusive.
    pub end: u32,
    /// The branch offsets that fall in this window, ascending (duplicates kept).
    pub offsets: Vec<u32>,
}

/// Clusters branch `offsets` into DS windows of base length `context_window` (the paper's `e`;
/// see the module doc for the exact rule). The result is sorted by `start`; every input
/// offset lands in exactly one window.
pub fn cluster_offsets(offsets: &[u32], context_window: u32) -> Vec<DsWindow> {
    let e = context_window;
    let mut sorted = offsets.to_vec();
    sorted.sort_unstable();
    let cap = u64::from(e) * 3;
    let mut windows: Vec<DsWindow> = Vec::new();
    for t in sorted {
        let base_end = t.saturating_add(e);
        if let Some(open) = windows.last_mut() {
            if t <= open.end {
                let grown = open.end.max(base_end);
                if u64::from(grown - open.start) <= cap {
                    open.end = grown;
                    open.offsets.push(t);
                    continue;
                }
                // The cap forces a new window; `t > open.start` here because
                // `grown - open.start > 3·e >= base_end - t`.
                open.end = t - 1;
            }
        }
        windows.push(DsWindow {
            start: t,
            end: base_end,
            offsets: vec![t],
        });
    }
    windows
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn w(start: u32, end: u32, offsets: &[u32]) -> DsWindow {
        DsWindow {
            start,
            end,
            offsets: offsets.to_vec(),
        }
    }

    #[test]
    fn empty_input_gives_no_window() {
        assert!(cluster_offsets(&[], 10).is_empty());
    }

    #[test]
    fn single_offset_gives_its_base_window() {
        assert_eq!(cluster_offsets(&[322], 10), vec![w(322, 332, &[322])]);
    }

    #[test]
    fn overlapping_offsets_merge_and_far_ones_do_not() {
        // Values from the user study: probe tasks with two branches.
        assert_eq!(
            cluster_offsets(&[269, 266], 10),
            vec![w(266, 279, &[266, 269])]
        );
        assert_eq!(
            cluster_offsets(&[145, 127], 10),
            vec![w(127, 137, &[127]), w(145, 155, &[145])]
        );
    }

    #[test]
    fn touching_windows_merge_but_adjacent_ones_do_not() {
        // [0,10] and [10,20] touch (share timestep 10): merged.
        assert_eq!(cluster_offsets(&[0, 10], 10), vec![w(0, 20, &[0, 10])]);
        // [0,10] and [11,21] do not share a timestep: separate.
        assert_eq!(
            cluster_offsets(&[0, 11], 10),
            vec![w(0, 10, &[0]), w(11, 21, &[11])]
        );
    }

    #[test]
    fn duplicates_stay_in_one_window() {
        assert_eq!(cluster_offsets(&[5, 5, 5], 10), vec![w(5, 15, &[5, 5, 5])]);
    }

    #[test]
    fn cap_starts_a_new_window_and_closes_the_old_one_before_it() {
        // 0,10,20 grow [0,30] (length 30 = 3e); 25 would grow it to [0,35]: new window.
        assert_eq!(
            cluster_offsets(&[0, 10, 20, 25], 10),
            vec![w(0, 24, &[0, 10, 20]), w(25, 35, &[25])]
        );
        // A chain of touching offsets is cut every time the cap is reached.
        assert_eq!(
            cluster_offsets(&[0, 10, 20, 30, 40, 50, 60], 10),
            vec![
                w(0, 29, &[0, 10, 20]),
                w(30, 59, &[30, 40, 50]),
                w(60, 70, &[60])
            ]
        );
    }

    #[test]
    fn zero_width_merges_only_equal_offsets() {
        assert_eq!(
            cluster_offsets(&[3, 3, 4], 0),
            vec![w(3, 3, &[3, 3]), w(4, 4, &[4])]
        );
    }

    #[test]
    fn offsets_near_the_top_saturate() {
        assert_eq!(
            cluster_offsets(&[u32::MAX - 2, u32::MAX], 10),
            vec![w(u32::MAX - 2, u32::MAX, &[u32::MAX - 2, u32::MAX])]
        );
    }

    proptest! {
        #[test]
        fn invariants_hold(offsets in proptest::collection::vec(0u32..2_000, 0..60), e in 0u32..40) {
            let windows = cluster_offsets(&offsets, e);
            let cap = u64::from(e) * 3;

            // Every offset is in exactly one window (as a multiset).
            let mut all: Vec<u32> = windows.iter().flat_map(|w| w.offsets.iter().copied()).collect();
            let mut expected = offsets.clone();
            all.sort_unstable();
            expected.sort_unstable();
            prop_assert_eq!(all, expected);

            for win in &windows {
                prop_assert!(!win.offsets.is_empty());
                prop_assert!(win.offsets.windows(2).all(|p| p[0] <= p[1]));
                prop_assert_eq!(win.start, win.offsets[0]);
                let last = *win.offsets.last().unwrap();
                prop_assert!(win.start <= win.end);
                prop_assert!(last <= win.end && win.end <= last + e);
                prop_assert!(u64::from(win.end - win.start) <= cap);
                // Inside a window consecutive base windows overlap or touch.
                prop_assert!(win.offsets.windows(2).all(|p| p[1] <= p[0] + e));
            }
            for pair in windows.windows(2) {
                let (a, b) = (&pair[0], &pair[1]);
                // Sorted and disjoint.
                prop_assert!(a.end < b.start);
                // Base windows that overlap or touch are split only where the cap forced it.
                let a_last = *a.offsets.last().unwrap();
                let touches = b.start <= a_last + e;
                if touches {
                    prop_assert!(u64::from(b.start + e - a.start) > cap);
                    prop_assert_eq!(a.end, b.start - 1);
                } else {
                    prop_assert_eq!(a.end, a_last + e);
                }
            }
        }
    }
}
