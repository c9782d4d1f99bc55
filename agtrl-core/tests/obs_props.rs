//! Property tests of `agtrl_core::obs`: nearest-first truncation with cut counts, row
//! order, role flags (and switching them off), the allow-mask rules, errors.
#![allow(clippy::indexing_slicing, clippy::unwrap_used, clippy::expect_used)]

use agtrl_core::graph::{CommGraph, GraphConfig};
use agtrl_core::obs::{MAX_ROWS, ObsBuilder, ObsError, ObsInfo, Observation, RoleFlags};
use proptest::prelude::*;

/// Caller features per row in these tests: [id, kind (0 self, 1 teammate, 2 entity), x].
const CALLER: usize = 3;
const FD: usize = CALLER + 2;

#[derive(Debug, Clone)]
struct Cand {
    /// Agent index for teammates, entity number for entities.
    id: usize,
    teammate: bool,
    pos: [f32; 2],
}

fn feat(c: &Cand) -> [f32; CALLER] {
    [c.id as f32, if c.teammate { 1.0 } else { 2.0 }, c.pos[0]]
}

/// A scene seen by agent 0 at `me_pos`: teammates 1..=t, entities 0..e, pushed in a
/// shuffled order; plus a random directed edge relation among agents 0..=t.
fn scene() -> impl Strategy<Value = ([f32; 2], Vec<Cand>, Vec<Vec<bool>>, usize, bool)> {
    (0usize..20, 0usize..20, 1usize..=20, any::<bool>()).prop_flat_map(|(t, e, r, snap)| {
        let pos = (-5.0f32..5.0, -5.0f32..5.0).prop_map(move |(x, y)| {
            if snap { [x.round(), y.round()] } else { [x, y] }
        });
        let me = pos.clone();
        let cands = prop::collection::vec(pos, t + e).prop_map(move |ps| {
            ps.into_iter()
                .enumerate()
                .map(|(k, pos)| Cand {
                    id: if k < t { k + 1 } else { k - t },
                    teammate: k < t,
                    pos,
                })
                .collect::<Vec<_>>()
        });
        (
            me,
            cands.prop_shuffle(),
            prop::collection::vec(prop::collection::vec(any::<bool>(), t + 1), t + 1),
            Just(r),
            any::<bool>(),
        )
    })
}

fn d2(a: [f32; 2], b: [f32; 2]) -> f32 {
    let (x, y) = (b[0] - a[0], b[1] - a[1]);
    x * x + y * y
}

/// Builds with the slice-level API into fresh buffers of `r` rows.
fn build(
    me_pos: [f32; 2],
    cands: &[Cand],
    edges: &[Vec<bool>],
    r: usize,
    flags: RoleFlags,
) -> (Vec<f32>, Vec<u64>, ObsInfo) {
    let mut rows = vec![f32::NAN; r * FD]; // garbage the builder must overwrite
    let mut allow = vec![u64::MAX; r];
    let mut b = ObsBuilder::new(
        &mut rows,
        &mut allow,
        FD,
        flags,
        0,
        me_pos,
        &[0.0, 0.0, me_pos[0]],
    )
    .unwrap();
    for c in cands {
        if c.teammate {
            b.push_teammate(c.id, c.pos, &feat(c)).unwrap();
        } else {
            b.push_entity(c.pos, &feat(c)).unwrap();
        }
    }
    let info = b.finish_with(|a, k| edges[a][k]);
    (rows, allow, info)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    /// The kept rows are exactly the R − 1 nearest candidates under (d², teammate first,
    /// push order), laid out teammates first then entities, each nearest first; the cut
    /// counts add up; padding is zero.
    #[test]
    fn truncation_keeps_the_nearest((me_pos, cands, edges, r, _) in scene()) {
        let (rows, _, info) = build(me_pos, &cands, &edges, r, RoleFlags::ALL);
        let mut keyed: Vec<(f32, u8, usize, &Cand)> = cands
            .iter()
            .enumerate()
            .map(|(seq, c)| (d2(me_pos, c.pos), u8::from(!c.teammate), seq, c))
            .collect();
        keyed.sort_by(|a, b| a.0.partial_cmp(&b.0).unwrap().then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
        let kept_n = keyed.len().min(r - 1);
        let (kept, cut) = keyed.split_at(kept_n);
        let mut layout: Vec<_> = kept.to_vec();
        layout.sort_by(|a, b| a.1.cmp(&b.1).then(a.0.partial_cmp(&b.0).unwrap()).then(a.2.cmp(&b.2)));

        prop_assert_eq!(info.n_rows, 1 + kept_n);
        prop_assert_eq!(info.n_teammates, kept.iter().filter(|k| k.1 == 0).count());
        prop_assert_eq!(info.n_entities, kept.iter().filter(|k| k.1 == 1).count());
        prop_assert_eq!(info.cut_teammates, cut.iter().filter(|k| k.1 == 0).count());
        prop_assert_eq!(info.cut_entities, cut.iter().filter(|k| k.1 == 1).count());
        prop_assert_eq!(info.cut(), cands.len() - kept_n);

        prop_assert_eq!(&rows[..FD], &[0.0, 0.0, me_pos[0], 1.0, 1.0][..]);
        for (row, k) in layout.iter().enumerate().map(|(i, k)| (i + 1, k)) {
            let c = k.3;
            let f = feat(c);
            let want = [f[0], f[1], f[2], 0.0, if c.teammate { 1.0 } else { 0.0 }];
            prop_assert_eq!(&rows[row * FD..(row + 1) * FD], &want[..], "row {}", row);
        }
        prop_assert!(rows[(1 + kept_n) * FD..].iter().all(|&x| x == 0.0), "padding is zero");
    }

    /// Every mask bit follows the documented rules.
    #[test]
    fn masks_follow_the_graph((me_pos, cands, edges, r, _) in scene()) {
        let (rows, allow, info) = build(me_pos, &cands, &edges, r, RoleFlags::ALL);
        let n = info.n_rows;
        prop_assert_eq!(allow[0].count_ones() as usize, n);
        // Row → agent index (teammates), from the id column.
        let agent_of = |row: usize| -> Option<usize> {
            (row == 0).then_some(0).or_else(|| {
                (row < n && rows[row * FD + 1] == 1.0).then(|| rows[row * FD] as usize)
            })
        };
        for (j, &mask) in allow.iter().enumerate() {
            for k in 0..r {
                let bit = mask >> k & 1 == 1;
                let want = if j == k {
                    true
                } else if j == 0 {
                    k < n
                } else if j >= n || k >= n {
                    false
                } else if let Some(a) = agent_of(j) {
                    // Teammate row: along graph edges to agent rows only.
                    agent_of(k).is_some_and(|b| edges[a][b])
                } else {
                    // Entity row: itself and the observer.
                    k == 0
                };
                prop_assert_eq!(bit, want, "allow[{}] bit {}", j, k);
            }
            prop_assert_eq!(mask >> r, 0, "no bits beyond max_rows");
        }
    }

    /// Switching a flag off zeroes its column and nothing else; the shape stays.
    #[test]
    fn flags_off_zero_their_column((me_pos, cands, edges, r, _) in scene()) {
        let (all, allow_all, info_all) = build(me_pos, &cands, &edges, r, RoleFlags::ALL);
        for flags in [
            RoleFlags { ag_in: false, is_ag: true },
            RoleFlags { ag_in: true, is_ag: false },
            RoleFlags::NONE,
        ] {
            let (rows, allow, info) = build(me_pos, &cands, &edges, r, flags);
            prop_assert_eq!(rows.len(), all.len());
            prop_assert_eq!(&allow, &allow_all);
            prop_assert_eq!(info, info_all);
            for row in 0..r {
                let (a, b) = (&all[row * FD..(row + 1) * FD], &rows[row * FD..(row + 1) * FD]);
                prop_assert_eq!(&a[..CALLER], &b[..CALLER]);
                prop_assert_eq!(b[CALLER], if flags.ag_in { a[CALLER] } else { 0.0 });
                prop_assert_eq!(b[CALLER + 1], if flags.is_ag { a[CALLER + 1] } else { 0.0 });
            }
        }
    }

    /// With distinct distances the result does not depend on the push order.
    #[test]
    fn push_order_does_not_matter((me_pos, cands, edges, r, _) in scene(), rev in any::<bool>()) {
        let mut ds: Vec<f32> = cands.iter().map(|c| d2(me_pos, c.pos)).collect();
        ds.sort_by(|a, b| a.partial_cmp(b).unwrap());
        prop_assume!(ds.windows(2).all(|w| w[0] < w[1]));
        let mut other = cands.clone();
        if rev { other.reverse() } else { other.sort_by(|a, b| a.pos[1].partial_cmp(&b.pos[1]).unwrap()) }
        prop_assert_eq!(build(me_pos, &cands, &edges, r, RoleFlags::ALL),
                        build(me_pos, &other, &edges, r, RoleFlags::ALL));
    }

    /// The owning wrapper produces exactly what the slice-level builder does.
    #[test]
    fn wrapper_equals_slice_builder((me_pos, cands, edges, _, _) in scene()) {
        let (rows, allow, info) = build(me_pos, &cands, &edges, 8, RoleFlags::ALL);
        let mut obs: Observation<8, FD> = Observation::new();
        // Reuse: a first, different build must not leak into the second.
        obs.builder(RoleFlags::NONE, 3, [9.0, 9.0], &[1.0; CALLER]).unwrap().finish_with(|_, _| true);
        let mut b = obs.builder(RoleFlags::ALL, 0, me_pos, &[0.0, 0.0, me_pos[0]]).unwrap();
        for c in &cands {
            if c.teammate {
                b.push_teammate(c.id, c.pos, &feat(c)).unwrap();
            } else {
                b.push_entity(c.pos, &feat(c)).unwrap();
            }
        }
        let got = b.finish_with(|a, k| edges[a][k]);
        prop_assert_eq!(got, info);
        prop_assert_eq!(obs.info(), info);
        prop_assert_eq!(obs.n_rows(), info.n_rows);
        prop_assert_eq!(obs.rows(), rows.as_slice());
        prop_assert_eq!(obs.allow(), allow.as_slice());
        prop_assert_eq!((obs.feat_dim(), obs.max_rows()), (FD, 8));
    }
}

/// End to end with a real `CommGraph`: the teammates are the graph neighbours and the
/// teammate rows' masks follow its edges (including the edge back to the observer).
#[test]
fn masks_from_comm_graph() {
    // Agent 0 at the origin facing +x; 1 ahead; 2 further ahead facing back at 0.
    let pos = [[0.0, 0.0], [0.5, 0.0], [1.0, 0.0]];
    let head = [0.0, 0.0, core::f32::consts::PI];
    let mut g: CommGraph<3, 3> = CommGraph::new(GraphConfig::new(1.2)).unwrap();
    g.build(&pos, &head).unwrap();
    assert_eq!(g.neighbours(0), &[1, 2]);
    assert_eq!(g.neighbours(1), &[2]);
    assert_eq!(g.neighbours(2), &[1, 0]);
    let mut obs: Observation<4, 3> = Observation::new();
    let mut b = obs.builder(RoleFlags::ALL, 0, pos[0], &[0.0]).unwrap();
    for &j in g.neighbours(0) {
        let j = usize::from(j);
        b.push_teammate(j, pos[j], &[j as f32]).unwrap();
    }
    let info = b.finish(&g);
    assert_eq!(info.n_rows, 3);
    // Rows: self, agent 1, agent 2, padding.
    assert_eq!(obs.row(1).unwrap(), &[1.0, 0.0, 1.0]);
    assert_eq!(obs.row(2).unwrap(), &[2.0, 0.0, 1.0]);
    assert_eq!(obs.allow(), &[0b0111, 0b0110, 0b0111, 0b1000]);
}

#[test]
fn bad_input_is_a_typed_error() {
    let f = [0.0; CALLER];
    let mut rows = vec![0.0; 4 * FD];
    let mut allow = vec![0; 4];
    let new = |rows: &mut [f32], allow: &mut [u64], fd, pos, feat: &[f32]| {
        ObsBuilder::new(rows, allow, fd, RoleFlags::ALL, 0, pos, feat).map(|_| ())
    };
    assert_eq!(
        new(&mut rows, &mut [], FD, [0.0; 2], &f),
        Err(ObsError::NoRows)
    );
    let mut big_rows = vec![0.0; 65 * FD];
    let mut big_allow = vec![0; 65];
    assert_eq!(
        new(&mut big_rows, &mut big_allow, FD, [0.0; 2], &f),
        Err(ObsError::TooManyRows { max_rows: 65 })
    );
    assert_eq!(
        new(
            &mut big_rows[..64 * FD],
            &mut big_allow[..64],
            FD,
            [0.0; 2],
            &f
        ),
        Ok(()),
        "64 rows is the documented maximum"
    );
    assert_eq!(MAX_ROWS, 64);
    assert_eq!(
        new(&mut rows[..4], &mut allow, 1, [0.0; 2], &[]),
        Err(ObsError::FeatDimTooSmall { feat_dim: 1 })
    );
    assert_eq!(
        new(&mut rows[..7], &mut allow, FD, [0.0; 2], &f),
        Err(ObsError::RowsLength {
            expected: 20,
            got: 7
        })
    );
    assert_eq!(
        new(&mut rows, &mut allow, FD, [0.0; 2], &[0.0; 2]),
        Err(ObsError::FeatureLength {
            expected: 3,
            got: 2
        })
    );
    assert_eq!(
        new(&mut rows, &mut allow, FD, [0.0; 2], &[0.0, f32::NAN, 0.0]),
        Err(ObsError::NonFiniteFeature { index: 1 })
    );
    assert_eq!(
        new(&mut rows, &mut allow, FD, [f32::INFINITY, 0.0], &f),
        Err(ObsError::NonFinitePosition)
    );

    // Refused pushes leave the builder unchanged.
    let mut b =
        ObsBuilder::new(&mut rows, &mut allow, FD, RoleFlags::ALL, 0, [0.0; 2], &f).unwrap();
    assert_eq!(
        b.push_teammate(0, [1.0, 0.0], &f),
        Err(ObsError::SelfAsTeammate)
    );
    assert_eq!(
        b.push_entity([0.0, f32::NAN], &f),
        Err(ObsError::NonFinitePosition)
    );
    assert_eq!(
        b.push_entity([0.0, 0.0], &[1.0; 4]),
        Err(ObsError::FeatureLength {
            expected: 3,
            got: 4
        })
    );
    assert_eq!(
        b.push_teammate(1, [0.0, 0.0], &[f32::NEG_INFINITY, 0.0, 0.0]),
        Err(ObsError::NonFiniteFeature { index: 0 })
    );
    assert_eq!((b.max_rows(), b.feat_dim()), (4, FD));
    let info = b.finish_with(|_, _| true);
    assert_eq!(
        info,
        ObsInfo {
            n_rows: 1,
            ..ObsInfo::default()
        }
    );
    for e in [
        ObsError::NoRows,
        ObsError::TooManyRows { max_rows: 65 },
        ObsError::SelfAsTeammate,
    ] {
        let e: &dyn core::error::Error = &e;
        assert!(!e.to_string().is_empty());
    }
}

/// R = 1: only the observer; everything pushed is cut.
#[test]
fn single_row_observation() {
    let mut obs: Observation<1, 2> = Observation::new();
    let mut b = obs.builder(RoleFlags::ALL, 0, [0.0; 2], &[]).unwrap();
    b.push_teammate(1, [0.1, 0.0], &[]).unwrap();
    b.push_entity([0.1, 0.0], &[]).unwrap();
    let info = b.finish_with(|_, _| true);
    assert_eq!(
        (info.n_rows, info.cut_teammates, info.cut_entities),
        (1, 1, 1)
    );
    assert_eq!(obs.rows(), &[1.0, 1.0]);
    assert_eq!(obs.allow(), &[1]);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    /// `finish(&graph)` (neighbour lists and a row table) writes exactly what
    /// `finish_with(graph.has_edge)` writes, on random graphs with dropout, for any
    /// observer (inside the graph or not), duplicate teammates, teammates outside the
    /// graph, entities and row limits.
    #[test]
    fn finish_with_graph_equals_finish_with_has_edge(
        pos in prop::collection::vec((-3.0f32..3.0, -3.0f32..3.0), 1..12),
        heads in prop::collection::vec(-3.2f32..3.2, 12),
        fov in prop::sample::select(vec![120.0f32, 360.0]),
        drop in 0.0f32..0.6,
        seed in any::<u64>(),
        me in 0usize..14,
        pushes in prop::collection::vec((0usize..14, any::<bool>(), -3.0f32..3.0, -3.0f32..3.0), 0..30),
        r in 1usize..=20,
    ) {
        let pts: Vec<[f32; 2]> = pos.iter().map(|&(x, y)| [x, y]).collect();
        let mut g: CommGraph<12, 5> =
            CommGraph::new(GraphConfig::new(2.0).with_fov(fov)).unwrap();
        g.build(&pts, &heads[..pts.len()]).unwrap();
        g.drop_with_probability(drop, &mut agtrl_core::rng::Rng::new(seed)).unwrap();
        let run = |with_graph: bool| {
            let mut rows = vec![7.0f32; r * FD];
            let mut allow = vec![0u64; r];
            let mut b = ObsBuilder::new(
                &mut rows, &mut allow, FD, RoleFlags::ALL, me, [0.0, 0.0], &[0.5; CALLER],
            )
            .unwrap();
            for &(id, teammate, x, y) in &pushes {
                let f = [id as f32, f32::from(u8::from(teammate)), x];
                if teammate && id != me {
                    b.push_teammate(id, [x, y], &f).unwrap();
                } else {
                    b.push_entity([x, y], &f).unwrap();
                }
            }
            let info = if with_graph { b.finish(&g) } else { b.finish_with(|a, k| g.has_edge(a, k)) };
            (info, rows.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), allow)
        };
        prop_assert_eq!(run(true), run(false));
    }
}
