//! The actuator allocation: the printed g(x) map, full rank 6.

mod common;

use common::{printed_wrench, Rng};
use nalgebra::{Matrix6, SVector};
use proptest::prelude::*;
use selftrig_plant::model::wrench;
use selftrig_plant::{allocation, BodyParams, Forces};

fn stacked(l: f64) -> Matrix6<f64> {
    let a = allocation(l);
    let mut w = Matrix6::zeros();
    w.fixed_view_mut::<3, 6>(0, 0).copy_from(&a.force);
    w.fixed_view_mut::<3, 6>(3, 0).copy_from(&a.torque);
    w
}

#[test]
fn allocation_has_rank_six() {
    for l in [0.1, 0.25, 0.5, 1.0, 2.0] {
        let sv = stacked(l).svd(false, false).singular_values;
        let max = sv.max();
        let min = sv.min();
        println!("l = {l}: singular values {:?}", sv.as_slice());
        assert!(min > 1e-6 * max, "rank deficient at l = {l}: {sv:?}");
        // Each pair (f1,f4), (f3,f6), (f2,f5) drives one force and one torque
        // axis through orthogonal rows of norms sqrt(2) and sqrt(2) l.
        let mut got: Vec<f64> = sv.iter().copied().collect();
        got.sort_by(f64::total_cmp);
        let mut want = vec![2f64.sqrt(); 3];
        want.extend([2f64.sqrt() * l; 3]);
        want.sort_by(f64::total_cmp);
        for (g, w) in got.iter().zip(&want) {
            assert!((g - w).abs() < 1e-12, "singular values {got:?}, expected {want:?}");
        }
    }
}

#[test]
fn allocation_basis_columns() {
    // Column by column, against the printed map.
    let l = 0.25;
    let w = stacked(l);
    for j in 0..6 {
        let mut f = Forces::zeros();
        f[j] = 1.0;
        let (fb, tb) = printed_wrench(l, &f);
        let col: SVector<f64, 6> = w.column(j).into_owned();
        for i in 0..3 {
            assert_eq!(col[i], fb[i], "force row {i}, column {j}");
            assert_eq!(col[3 + i], tb[i], "torque row {i}, column {j}");
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn allocation_matches_printed_map(
        f in proptest::array::uniform6(-50.0f64..50.0),
        l in 0.05f64..1.0,
    ) {
        let f = Forces::from(f);
        let a = allocation(l);
        let (fb, tb) = printed_wrench(l, &f);
        prop_assert!((a.force * f - fb).amax() < 1e-12);
        prop_assert!((a.torque * f - tb).amax() < 1e-12);
        let body = BodyParams { arm: l, ..BodyParams::paper_nominal() };
        let (wf, wt) = wrench(&body, &f);
        prop_assert!((wf - fb).amax() < 1e-12);
        prop_assert!((wt - tb).amax() < 1e-12);
    }
}

#[test]
fn allocation_inverse_reaches_any_wrench() {
    // Full rank means any body wrench is reachable: solve and reapply.
    let mut rng = Rng::new(11);
    let w = stacked(0.25);
    let inv = w.try_inverse().expect("invertible");
    for _ in 0..100 {
        let target: SVector<f64, 6> = SVector::from_fn(|_, _| rng.range(-20.0, 20.0));
        let f = inv * target;
        let (fb, tb) = printed_wrench(0.25, &f);
        assert!((fb - target.fixed_rows::<3>(0)).amax() < 1e-11);
        assert!((tb - target.fixed_rows::<3>(3)).amax() < 1e-11);
    }
}
