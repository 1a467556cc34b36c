//! The `adaptive` policy: a drift estimate with an uncertainty, the hold
//! that keeps the predicted error inside the user's budget, a watchdog
//! bounded by the budget, and periodic fallback when the estimate cannot be
//! trusted.
//!
//! What grows the error during a hold (see [`crate::drift`] for the model):
//! the INDI increment cancels the unmodelled acceleration present at the
//! sample, so only its *change* `d(t) - d(t_k)` acts during the hold. It
//! does so in two ways:
//!
//! - a drift seen at the sample (`J = |unmodelled_accel| / tau_prev`) adds a
//!   mean `J tau / 2` per hold, a static error `J tau / (2 K_p)`: hold at most
//!   `tau_drift = 2 K_p tol / J_hat` (position; `K_p tol_att` for the
//!   quaternion vector part, half the angle);
//! - a change that *starts* during the hold (a gust's onset) goes unseen
//!   until the next sample and grows the error open-loop as `J_0 tau^3 / 6`,
//!   `J_0` the steepest onset to expect: the watchdog
//!   `tau_watch = (6 tol / J_0)^(1/3)`, at most [`MAX_WATCH_S`] (a step has
//!   no jerk limit) and `m_max`.
//!
//! `J_hat` is not the last estimate alone: `J_hat = J + TREND (J - J_prev)^+`
//! (a drift that is growing will be larger over the next hold: a gust's
//! rising edge) held as a peak that decays with [`MEMORY_S`], so a quiet
//! sample at a half-sine's crest does not open a long hold inside a gust.
//! A drift that has bound every hold for [`SUSTAIN_S`] is not a gust but
//! continuous (the paper helix's oscillating mass): its peak decays with
//! [`LONG_MEMORY_S`] instead, so the hold settles to the shortest the drift
//! recently needed, a steady interval, rather than alternating 1-3 ticks,
//! which tracks worse than periodic sampling at the same mean rate.
//!
//! # A drift that keeps binding: periodic at its interval (issue 24)
//!
//! On a continuously disturbed flight (the paper helix's swinging mass,
//! rotor drag, a slung payload) periodic sampling is close to the best a
//! trigger can do: the error grows with the interval and its square is
//! convex in it, so a mix of holds needs more samples than the one
//! interval reaching the same error. So once the drift has bound for
//! [`SUSTAIN_S`] (binding: it allows less than [`BIND_WATCHDOGS`] watchdog
//! holds), the policy locks the hold to the drift rule's hold at that
//! moment and is periodic. Three things keep it from costing more samples
//! than periodic sampling at that interval over the flight:
//!
//! - **a debt**: the samples the drift rule took beyond periodic sampling
//!   at the locked interval since the drift began to bind (a step's or a
//!   gust's short holds before the lock) are paid back with holds one tick
//!   longer until the count is even ([`DEBT_SLACK`]);
//! - **a step releases its peak**: a drift that halves or more per sample
//!   within [`STEP_WINDOW_S`] of its peak is a step's transient (the paper
//!   helix's change of inertia: 364, 174, 76, 38, 15 m/s^3 tick by tick),
//!   not a gust's (a half-sine of 0.25 s cannot halve its drift in 20 ms),
//!   so the peak follows it down instead of decaying over [`MEMORY_S`]:
//!   the step cost 70-110 samples every tick before;
//! - **no error servo**: the interval moves only up, by one tick once the
//!   drift rule has allowed a longer hold at every sample for
//!   [`LENGTHEN_AFTER_S`], and down only when the error is beyond
//!   [`FALLBACK_AT`] budgets. The first lock's servo on the error reached
//!   hunted (4, 3, 2, unlock, relock at 4, ... on `mismatch-helix`, where
//!   the 2 s RMS over the budget crossed 1 at every swing).
//!
//! The lock ends when the drift stops binding. Root causes found on the
//! training seeds (per-seed rows of `selftrig eval --seeds 0..40 --policy
//! adaptive --tol-grid 0.5,1,2,4,8,16`): every cell below 1 at 4-16 mm was
//! a mean interval 0.2-0.7 ticks below the periodic interval it matched
//! (1846 samples against periodic 4's 1750 at 8 mm), from the step's
//! 1-tick run, the drift rule's 1-2 tick mix before the lock (LOCK_MIN 3
//! left it unlocked for 6 s at 4 mm) and the servo's moves; the cells at
//! 0.50 at 0.5-2 mm are the step seen 8-9 ticks late by the 10-tick
//! watchdog (0-2 ticks late: ratio 1.00), after which adaptive samples
//! every tick and flies 1.02 mm against periodic 2's 1.02 mm, which sees
//! the step at its tick (6 s is on every periodic grid dividing 3000).
//!
//! Training seeds 0-19 of `gusty-paper-helix` / `gusty-drag-helix`
//! (`selftrig eval --family gusty-paper-helix --family gusty-drag-helix
//! --seeds 0..20 --policy adaptive --tol-grid 0.5,1,2,4,8,16`), median /
//! minimum ratio at equal position RMS per budget 0.5 / 1 / 2 / 4 / 8 / 16 mm:
//!
//! | variant | gusty-paper-helix | gusty-drag-helix |
//! |---|---|---|
//! | the first lock (LOCK_MIN 3, error servo) | 1.00 1.00 1.00 1.06 1.05 1.00 / 0.50 1.00 0.50 0.75 0.94 0.92 | 1.00 1.02 1.03 0.96 1.05 1.00 / 1.00 1.00 1.03 0.76 0.89 0.92 |
//! | debt, no servo, LOCK_MIN 3 | 1.00 1.00 1.00 0.94 1.00 0.97 / 0.50 1.00 1.00 0.70 1.00 0.90 | 1.00 1.10 1.25 1.00 1.00 0.97 / 1.00 0.70 1.00 0.75 0.87 0.89 |
//! | the same, a lock at any hold | 1.00 1.00 1.00 1.00 1.00 0.97 / 0.50 1.00 1.00 1.00 1.00 0.90 | 1.00 2.00 1.25 1.00 1.00 0.97 / 1.00 1.00 1.00 0.50 0.87 0.89 |
//! | the same, paid back with holds `lock + ceil(lock / 4)` | 1.00 1.00 1.00 1.00 1.00 0.91 / 1.00 1.00 1.00 1.00 1.00 0.89 | 1.00 2.00 1.25 1.00 1.00 0.91 / 1.00 1.00 1.00 0.99 0.87 0.89 |
//! | any hold, `lock + 1`, a step releases its peak | 1.00 1.00 1.00 1.00 1.00 1.00 / 1.00 1.00 1.00 1.00 1.00 1.00 | 1.00 2.00 1.25 1.00 1.00 1.00 / 1.00 1.00 1.00 0.50 1.00 0.98 |
//! | **the same, lengthening after 2 s** (1 s: drag minimum 0.56 at 2 mm) | the same | the same |
//! | the same, and a lock yields to a drift rule asking for a third of it (seeds 0-39) | 1.00 everywhere | 1.00 2.00 1.00 1.00 1.00 1.00 / 1.00 1.00 1.00 0.50 0.81 0.98 |
//!
//! The bold row on all training seeds 0-99 (`--seeds train`; run with a
//! debt slack of half a sample, [`DEBT_SLACK`] came after: on seeds 0-39 of
//! the three helix families it changed only mismatch-helix's medians at
//! 0.5 and 1 mm, 1.11 and 1.07 to 1.07 and 1.05), median / minimum per
//! budget: gusty-hover 4.54 2.84 1.75 1.22 1.11 1.11 / 1.67
//! 1.76 1.40 1.08 1.10 1.00; gusty-slow-helix 4.51 2.36 1.67 1.20 1.10 1.00
//! / 1.81 1.70 1.21 0.99 1.00 1.00; gusty-paper-helix 1.00 at every budget
//! and seed; mismatch-helix 1.08 1.10 1.00 1.00 1.11 1.00 / 0.99 1.00 1.00
//! 1.00 1.00 1.00; gusty-drag-helix 1.00 1.10 1.25 1.00 1.00 1.00 / 1.00
//! 0.51 1.00 0.50 1.00 0.98 (two decimals: the exact minima are 0.9986 on
//! gusty-paper-helix, 0.9905 on mismatch-helix, 0.9907 on
//! gusty-slow-helix: one to three samples over periodic's count, from the
//! watchdog's phase at the window's start). On seeds 0-39, against the
//! first lock: the gust families' 0.5 mm medians 4.25 and 4.26 became 4.54
//! and 4.60, the minimum over every budget of gusty-paper-helix 0.50
//! became 0.9986, of mismatch-helix 0.77 became 0.99, of gusty-drag-helix
//! 0.76 became 0.50. What stays below 0.99 (gusty-drag-helix only, 24 of
//! 600 cells): a lock set on the rotor drag before the onset that holds
//! through the step (0.51-0.82 at 1 mm: locked at 3 from 4 s to 12 s, then
//! every tick), the step seen 9 ticks late (0.50 at 4 mm, seeds 9 and 70),
//! and a sample or two over periodic at 4 and 16 mm (0.98-0.99).
//!
//! # Quiet holds on the periodic grid (issue 24, section 1)
//!
//! What was left below 1 on training seeds 0-39 (`selftrig eval --policy
//! adaptive --seeds 0..40 --tol-grid 0.5,1,2,4,8,16`, per-seed rows): on
//! `mismatch-helix` and at 8-16 mm on `gusty-slow-helix`, a quiet flight at
//! the 10-tick watchdog is periodic sampling every 10 ticks at another
//! phase, and the window [onset, end] then holds one sample more than
//! periodic 10's (696 against 695: 0.9986); on `gusty-drag-helix` at 4 mm
//! (seed 9, 0.50) the watchdog's phase put its sample 9 ticks after the
//! 6 s step, which lies on every periodic grid dividing 3000 ticks. So
//! after [`ALIGN_AFTER`] watchdog holds in a row each quiet hold is one
//! tick shorter until the samples fall on multiples of the watchdog from
//! t = 0: the ticks periodic sampling at the watchdog takes. One tick at a
//! time, not at once: a hold cut to 1-2 ticks makes the next drift
//! estimate `|r| / elapsed` of a short hold, and on `gusty-paper-helix` at
//! 16 mm (seeds 20 and 30) that locked the hold at 1 tick for seconds
//! (0.66). Training seeds 0-39, median / minimum per budget 0.5 / 1 / 2 /
//! 4 / 8 / 16 mm, before and after (the run of the dev variant, which
//! differed only in not clearing the run of quiet holds while locked):
//!
//! | family | before | after |
//! |---|---|---|
//! | gusty-hover | 4.54 3.07 1.76 1.21 1.11 1.11 / 2.61 1.86 1.46 1.08 1.10 1.00 | 4.54 3.04 1.76 1.21 1.11 1.11 / 2.34 1.74 1.45 1.09 1.10 1.00 |
//! | gusty-slow-helix | 4.60 2.58 1.71 1.21 1.11 1.00 / 1.81 1.78 1.26 0.99 0.998 0.998 | 4.37 2.42 1.69 1.21 1.10 1.00 / 2.10 1.78 1.25 1.07 0.9965 0.998 |
//! | gusty-paper-helix | 1.00 everywhere / 1.00 everywhere | the same |
//! | mismatch-helix | 1.07 1.05 1.00 1.11 1.11 1.11 / 0.998 everywhere | 1.07 1.11 1.11 1.11 1.11 1.00 / 1.00 1.00 0.9985 1.00 1.00 1.00 |
//! | gusty-drag-helix | 1.00 1.10 1.25 1.00 1.00 1.00 / 1.00 0.51 1.00 0.50 0.997 0.978 | the same medians / 1.00 0.51 1.00 0.99 0.997 0.978 |
//!
//! The 0.5 and 1 mm medians of `gusty-slow-helix` fall because the ratio
//! there is bimodal (about 4.6 where adaptive's RMS is below periodic
//! 1's, about 2.4 where it is just above), and a few seeds moved across by
//! a hair of RMS; the median sits between the modes. What this does not
//! fix (diagnosed, not built): on `gusty-drag-helix` at 1 mm a lock set on
//! the rotor drag before the onset (8 ticks on seed 37) holds through the
//! step until the error passes four budgets, 170 ms, then steps down to 1
//! tick and never lengthens again (it needs a longer hold allowed at every
//! sample for 2 s); and after the step the *attitude* budget binds at 1-2
//! ticks (drift 5-7 /s^3 of the quaternion's vector part) while the
//! attitude error reached is a third of its budget and the score is
//! position RMS. Both call for the error-budget servo of the issue (a lock
//! that follows a stronger drift down at once and lengthens while the
//! error reached stays well under the budget), which has to settle before
//! the scored window: a lock that walks 1, 2, ..., 8 ticks through the
//! window mixes intervals, and the error's square is convex in the
//! interval (half a window at 1 tick and half at 10 needs about 4 times
//! the samples of the one interval reaching the same RMS).
//!
//! # A step under the lock yields (issue 24)
//!
//! The first of those two is fixed, without the servo: a lock yields to the drift rule when
//! the rule asks for [`YIELD_FALL`] times less than the locked interval
//! (a third or less) at a drift of [`STEP_JERK`] or more, a step's and not
//! a gust's. The interval locked on the old drift (rotor drag before the
//! onset) says nothing about the plant after the step; the drift rule
//! takes the step's transient (its peak released as before) and a lock
//! forms afresh once the new drift has bound for [`SUSTAIN_S`], its debt
//! counted from the step. On `gusty-drag-helix` seed 37 at 1 mm the lock
//! (holds of 8 ticks) yields at 6.012 s, the first sample after the step
//! (drift 64 m/s^3 and 107 /s^3 of the quaternion's vector part in a dev
//! build), instead of holding for 170 ms: 6994 samples at 0.925 mm, ratio
//! 1.0009 against periodic 1 (0.51 before). What stays
//! (not built): after the step the attitude budget binds at 1-2 ticks, so
//! a lock set before the onset at 2-4 mm no longer holds through it, and
//! the flight honours the attitude budget it used to exceed: mean over
//! seeds 0-39 at 2 mm 6984 samples, 0.86 mm, 1.79 mrad (budget 3 mrad)
//! against 1400, 2.02 mm, 7.11 mrad before; at 4 mm 3418, 1.18 mm, 3.48
//! mrad (budget 6) against 1960, 2.20 mm, 7.59 mrad. Both are periodic at
//! their interval (ratio about 1.00), so the 1 and 2 mm medians fall from
//! 1.10 and 1.25 to 1.00. A lengthening that would spend the attitude
//! budget has to jump to its interval, not walk (not built; an estimate
//! from seed 37's periodic curve, 1.05 / 1.34 / 1.67 mm at 2 / 3 / 4
//! ticks: a lock at 2 ticks for 2 s, 3 for 2 s and 4 for 9 s takes 2792
//! samples for 1.54 mm RMS, which periodic 3 beats with 2167: 0.78).
//!
//! Training seeds 0-39 (`selftrig eval --seeds 0..40 --policy adaptive
//! --tol-grid 0.5,1,2,4,8,16`, per-seed rows from `eval.csv`), median /
//! minimum ratio at equal position RMS per budget 0.5 / 1 / 2 / 4 / 8 /
//! 16 mm, `gusty-drag-helix` (each variant run on that family; the other
//! four as noted):
//!
//! | variant | gusty-drag-helix | the other families |
//! |---|---|---|
//! | before (the quiet-holds row above) | 1.00 1.10 1.25 1.00 1.00 1.00 / 1.00 0.5066 1.00 0.9865 0.9970 0.9777 | |
//! | locked holds drift onto the lock's grid from t = 0 (one tick longer while off it), no yield | 1.00 1.50 1.25 1.14 1.00 1.00 / the same minima (seed 10 at 1 mm 0.82, seed 6 0.98) | |
//! | that, and a lock yields to any drift asking for a third of it | 1.00 everywhere / 1.00 1.00 1.00 0.9890 0.8111 0.9777 (a gust at 7.3 s unlocked seed 17 at 8 mm, relocked at 5) | |
//! | the same, yielding one sample later, on a step's fall (the drift halved, [`STEP_FALL`]) | 1.00 everywhere / 1.00 1.00 1.00 0.9661 0.9579 0.9777 (gusts' falls, seeds 36 and 17) | |
//! | the grid, yielding at a drift of [`STEP_JERK`] | 1.00 everywhere / 1.00 1.00 1.00 0.9865 0.9970 0.9777 | mismatch-helix 0.5 mm median 1.07 to 1.06, no minimum up |
//! | **no grid, yielding at a drift of [`STEP_JERK`]** (15 and 60 the same) | the same | medians and minima unchanged; 7 `gusty-paper-helix` cells at 0.5 mm 1.013 to 1.000 |
//!
//! The bold row on all five families, seeds 0-39, before / after (the
//! exact minima below 1; besides `gusty-drag-helix`, only 7 cells of
//! `gusty-paper-helix` at 0.5 mm change, 1.013 to 1.000: a lock held
//! through its step had sampled 6913 times for less RMS than periodic 1;
//! yielding, it samples every tick, 6999):
//!
//! | family | before | after |
//! |---|---|---|
//! | gusty-hover | 4.54 3.04 1.76 1.21 1.11 1.11 / 2.34 1.74 1.45 1.09 1.10 1.00 | the same |
//! | gusty-slow-helix | 4.37 2.42 1.69 1.21 1.10 1.00 / 2.10 1.78 1.25 1.07 0.9965 0.9977 | the same |
//! | gusty-paper-helix | 1.00 everywhere / 1.00 everywhere | the same |
//! | mismatch-helix | 1.07 1.11 1.11 1.11 1.11 1.00 / 1.00 1.00 0.9985 1.00 1.00 1.00 | the same |
//! | gusty-drag-helix | 1.00 1.10 1.25 1.00 1.00 1.00 / 1.00 0.5066 1.00 0.9865 0.9970 0.9777 | 1.00 1.00 1.00 1.00 1.00 1.00 / 1.00 1.00 1.00 0.9865 0.9970 0.9777 |
//!
//! On all training seeds 0-99 (`--seeds train`), before / after the
//! same: gusty-hover 4.55 2.79 1.75 1.21 1.11 1.11 / 1.63 1.74 1.40 1.09
//! 1.10 1.00, gusty-slow-helix 4.20 2.34 1.66 1.20 1.10 1.00 / 1.89 1.42
//! 1.20 0.9942 0.9942 0.9977, gusty-paper-helix 1.00 everywhere,
//! mismatch-helix 1.06 1.11 1.11 1.11 1.11 1.00 / 0.9920 1.00 0.9985 1.00
//! 1.00 1.00, all unchanged (20 `gusty-paper-helix` cells at 0.5 mm 1.013
//! to 1.000); gusty-drag-helix 1.00 1.10 1.25 1.00 1.00 1.00 / 1.00
//! 0.5061 1.00 0.9865 0.9964 0.9777 before, 1.00 1.00 1.00 1.00 1.00
//! 1.00 / 1.00 1.00 1.00 0.9865 0.9964 0.9777 after (mean samples at 1 /
//! 2 / 4 mm 5223 / 1568 / 2193 before, 5634 / 6989 / 3672 after; mean
//! attitude RMS 2.76 / 6.95 / 7.34 mrad before, 2.31 / 1.79 / 3.31
//! after, budgets 1.5 / 3 / 6).
//!
//! The estimate is unreliable when the residual is not finite or when the
//! error at the sample is already beyond the budget (a disturbance larger
//! than the model of a drift explains, or a restart): then the policy falls
//! back to periodic sampling every [`FALLBACK_TICKS`] until the error is back
//! inside the budget. The first sample, which has no estimate, is such a case.
//!
//! # How the constants were chosen
//!
//! Every constant below except the user's budget and `m_max` was chosen on
//! training seeds of the four scenario families (`docs/scenarios.md`) and
//! frozen. First round, seeds 0-4: ONSET_JERK 50, 200, 600 m/s^3, TREND 0
//! and 1, MEMORY_S 0.02 and 0.05 s; 600 / 1 / 0.05 had the best median
//! ratio on the gust families. Second round, seeds 0-19 (`selftrig eval
//! --seeds 0..20`), median / minimum of the ratio at equal position RMS:
//!
//! | variant | gusty-hover 0.5 mm | gusty-paper-helix 4 mm | mismatch-helix (then a calm window), all |
//! |---|---|---|---|
//! | first round (no cap, no long memory) | 4.09 / 2.17 | 0.52 / 0.50 | 0.42 / 0.22 |
//! | watchdog cap 20 ms | 4.09 / 2.17 | 0.78 / 0.76 | 0.33 / 0.22 |
//! | cap 12 ms | 3.63 / 3.12 | 0.78 / 0.76 | 0.21 / 0.17 |
//! | cap 20 ms, MEMORY_S 0.3 s always | 2.88 / 2.42 | 1.37 / 1.33 | 0.33 / 0.22 |
//! | cap 20 ms, long memory 0.3 s after 1 s | 4.09 / 2.17 | 1.42 / 0.73 | 0.33 / 0.22 |
//! | cap 20 ms, long memory 1 s after 1 s | 4.09 / 2.17 | 1.27 / 1.21 | 0.33 / 0.22 |
//! | the same, SUSTAIN_S 0.5 s | 4.08 / 2.17 | 1.42 / 0.73 | 0.33 / 0.22 |
//! | the same, cap 16 / 18 / 22 / 24 ms | 4.09 / 2.17 | 1.27 / 0.64 / 1.27 / 0.64 (medians) | 0.28 - 0.39 / 0.22 |
//! | the same, TREND 0 | 4.17 / 3.49 | 1.45 / 1.35 (but 0.50 at 1 mm) | 0.33 / 0.22 |
//! | **the same, ONSET_JERK 300 m/s^3** (20 ms watchdog from 0.5 mm up) | 4.33 / 2.25 | 1.27 / 1.21 | 0.33 / 0.26 |
//! | no cap and a 128 ms watchdog (m_max 64; seeds 0-4) | 0.11 / 0.09 | 0.11 / 0.09 | 1.28 / 1.28 |
//!
//! The bold row and "cap 20 ms, long memory 1 s after 1 s" (the same with
//! ONSET_JERK 600) were then checked on seeds 20-59 (`--seeds 20..60`):
//! median 4.22 and 4.22 on gusty-hover and gusty-slow-helix at 0.5 mm with
//! ONSET_JERK 300, 3.99 and 3.99 with 600 (minimum 2.17 and 1.58 against
//! 2.35 and 1.80); both at least 1.00 on gusty-paper-helix at every
//! tolerance, and both 0.99 on one gusty-slow-helix seed at 4 mm (also with
//! caps 16 and 18 ms). The constants are the bold row's. The paper-helix
//! figure at 4 mm depends on where its onset step (at 6 s in every seed)
//! falls between two watchdog samples, hence the jumps between neighbouring
//! caps. The default budget 0.5 mm / 0.75 mrad is the grid tolerance with
//! the best median ratio on the gust families. Results are reported on test
//! seeds only (2000 and up; 1000-1019, the test seeds of earlier
//! rounds, are retired).
//!
//! Third round (`mismatch-helix` now scores a swinging payload from a drawn
//! onset instead of the start transient's tail; training seeds 0-9,
//! `selftrig eval --seeds 0..10 --policy adaptive`, each variant one
//! build): median ratio at equal position RMS at 1 / 2 / 4 mm, and the
//! minimum over seeds and the grid. None was better than the frozen
//! constants on every goal, so they stay:
//!
//! | variant | gusty-hover | gusty-slow-helix | min hover / slow | min paper | min mismatch |
//! |---|---|---|---|---|---|
//! | **frozen constants** | 2.90 / 1.69 / 1.20 | 2.48 / 1.73 / 1.20 | 1.09 / 1.08 | 1.00 | 0.998 |
//! | long watchdog `(6 tol / 30)^(1/3)` after 0.5 s calm | 0.98 / 1.42 / 0.70 | 1.28 / 0.96 / 0.89 | 0.43 / 0.45 | 0.12 | 0.73 |
//! | the same after 2 s, drift below 1/4 of the budget | 1.41 / 0.90 / 0.86 | 1.77 / 1.15 / 0.92 | 0.35 / 0.38 | 1.00 | 1.00 |
//! | the same after 3 s | 2.22 / 1.64 / 1.20 | 2.10 / 1.48 / 1.09 | 0.88 / 0.35 | 1.00 | 0.999 |
//! | long watchdog after 4 s calm | 2.90 / 1.69 / 1.20 | 2.48 / 1.73 / 1.20 | 1.09 / 1.08 | 1.00 | 0.57 |
//! | MAX_WATCH_S 30 ms | 2.50 / 1.96 / 1.41 | 2.42 / 1.99 / 1.44 | 1.22 / 1.18 | 0.50 | 0.999 |
//! | MAX_WATCH_S 45 ms (the budget law uncapped on this grid) | 2.50 / 2.09 / 1.56 | 2.42 / 1.90 / 1.64 | 1.34 / 1.43 | 0.50 | 0.999 |
//! | MEMORY_S 0.03 s | 2.96 / 1.71 / 1.21 | 2.54 / 1.74 / 1.20 | 1.10 / 1.08 | 0.50 | 0.998 |
//! | MEMORY_S 0.08 s | 2.82 / 1.71 / 1.21 | 2.79 / 1.70 / 1.21 | 1.09 / 1.08 | 1.00 | 0.998 |
//! | TREND 0.5 | 2.21 / 1.71 / 1.21 | 2.50 / 1.73 / 1.21 | 1.09 / 1.09 | 1.00 | 0.998 |
//! | TREND 0.5, MEMORY_S 0.03 s | 2.74 / 1.68 / 1.20 | 2.33 / 1.65 / 1.21 | 1.09 / 1.09 | 1.00 | 0.998 |
//!
//! Why the gust families stay below 3 at loose budgets: a gust's onset is
//! seen only at the next sample, and its error while unseen grows as the
//! cube of the hold, so the quiet-time watchdog `W` cannot grow much
//! (every long-watchdog row). With `W` = 10 ticks, gusts a fraction
//! `d` ~ 0.2 of the time (mean length 0.575 s, mean gap 2.25 s) and holds
//! of `g` ticks in gusts, the ratio is about `1 / ((1 - d) g / W + d)`: 3.6,
//! 2.8, 1.7 and 1.2 for g = 1, 2, 5 and 8, the periodic intervals that
//! match adaptive at 0.5, 1, 2 and 4 mm (measured 4.3, 2.9, 1.7, 1.2).
//! Ratio 3 needs `g <= 1.7` ticks at `W` = 10, i.e. a budget of about
//! 0.8 mm or less; reaching it at 4 mm would mean ignoring the budget.
//! A longer cap helps at 2 and 4 mm but loses the paper helix's onset step
//! (at 6 s in every seed) for one more tick: 0.50 there.
//!
//! On `mismatch-helix` the payload's drift is smooth and never stops, so
//! periodic sampling is close to the best; where the drift rule does not
//! bind, adaptive holds its watchdog and is periodic every 10 ticks at
//! another phase: the minimum 0.998 is one sample more over the window
//! (696 against 695). A long watchdog there mixes long and short holds,
//! which costs more error than uniform holds at the same mean (4 s row).
//!
//! ```
//! use selftrig_scheduler::{Adaptive, DecisionInput, LinearDesign, TriggerPolicy};
//!
//! let design = LinearDesign::default(); // K_p = 6.3, dT = 2 ms
//! let mut p = Adaptive::new(&design, 50, 0.001, 0.0015).unwrap();
//! let mut input = DecisionInput { t: 0.0, xi: [0.0; 12], unmodelled_accel: [0.0; 6] };
//! assert_eq!(p.decide(&input).m, 1); // no estimate yet
//! input.t = 0.002;
//! let quiet = p.decide(&input).m; // no drift: the watchdog's hold
//! assert_eq!(quiet, 10); // (6 * 1 mm / 300 m/s^3)^(1/3) = 27 ms, capped at 20 ms
//! input.t += f64::from(quiet) * 0.002;
//! input.unmodelled_accel[3] = 0.05; // a gust's onset
//! assert!(p.decide(&input).m < quiet);
//! ```

use crate::design::LinearDesign;
use crate::drift::DriftRateError;
use crate::policy::{DecisionInput, TriggerPolicy};
use crate::table::{Decision, ErrorSums};
use crate::MAX_HORIZON;

/// Weight of the drift's growth over the last interval in the prediction
/// for the next one (frozen on training seeds).
pub const TREND: f64 = 1.0;
/// Decay time of the held drift peak, s (frozen on training seeds).
pub const MEMORY_S: f64 = 0.05;
/// The decay time once the drift has bound every hold for [`SUSTAIN_S`], s
/// (frozen on training seeds).
pub const LONG_MEMORY_S: f64 = 1.0;
/// How long the drift must bind every hold to count as continuous, s
/// (frozen on training seeds).
pub const SUSTAIN_S: f64 = 1.0;
/// The onset jerk the watchdog guards against, m/s^3 (position; the
/// attitude's, in quaternion vector part /s^3, is half): the watchdog is
/// `tau_w = (6 tol / ONSET_JERK)^(1/3)`. Far above any gust's own onset (a
/// half-sine's pi A / L is at most 10 m/s^3 in the families), because the
/// unseen growth must stay small against what the drift rule actually
/// leaves (about a tenth of the budget), not against the whole budget
/// (frozen on training seeds).
pub const ONSET_JERK: f64 = 300.0;
/// The longest watchdog hold, s, whatever the budget: a step (the paper
/// helix's mass and inertia change at its onset) has no jerk limit, and
/// every tick it goes unseen adds velocity error the loop then has to take
/// out (frozen on training seeds).
pub const MAX_WATCH_S: f64 = 0.02;
/// A drift counts as binding while the hold it allows is below this many
/// watchdog holds (issue 24, frozen on training seeds).
pub const BIND_WATCHDOGS: f64 = 2.0;
/// A locked interval lengthens by one tick once the drift rule has allowed
/// a longer hold at every sample for this long, s (issue 24, frozen on
/// training seeds).
pub const LENGTHEN_AFTER_S: f64 = 2.0;
/// A drift that falls to this fraction or less of the last sample's within
/// [`STEP_WINDOW_S`] of its peak is a step's transient, not a gust's: the
/// peak follows it down (issue 24, frozen on training seeds).
pub const STEP_FALL: f64 = 0.5;
/// See [`STEP_FALL`], s: a half-sine gust of the families (0.25 s or
/// longer) cannot halve its drift this soon after its peak drift.
pub const STEP_WINDOW_S: f64 = 0.02;
/// The steady interval's debt, samples, below which no longer hold is
/// added (rounding only: a debt is paid back in full).
pub const DEBT_SLACK: f64 = 1e-6;
/// Quiet holds (the watchdog's) in a row after which each is shortened by
/// one tick until the samples fall on the watchdog's grid of ticks from
/// t = 0, as a periodic schedule at that interval would sample (issue 24:
/// the same samples in a scored window, a step on the grid seen at its
/// tick; frozen on training seeds).
pub const ALIGN_AFTER: u32 = 2;
/// A lock yields to the drift rule when the rule asks for at most
/// `1 / YIELD_FALL` of the locked interval at a drift of [`STEP_JERK`] or
/// more: a step under the lock (issue 24, chosen on training seeds).
pub const YIELD_FALL: u32 = 3;
/// The drift, m/s^3 (position) or /s^3 (quaternion vector part), from
/// which a drift asking for a third of the lock is a step's and not a
/// gust's: three times the steepest a gust of the families reaches (a
/// half-sine's `pi A / L` is at most 10; up to 14 measured at a locked
/// sample on seeds 17 and 36 of `gusty-drag-helix`), a fifth or less of the
/// paper helix's step at the first sample after it (64-164 m/s^3 and
/// 107-287 /s^3 there). 15 and 60 gave the same eval (issue 24, chosen
/// on training seeds).
pub const STEP_JERK: f64 = 30.0;
/// The hold while the estimate is unreliable, ticks (frozen on training seeds).
pub const FALLBACK_TICKS: u32 = 1;
/// An error at the sample beyond this many budgets marks the estimate
/// unreliable (frozen on training seeds).
pub const FALLBACK_AT: f64 = 4.0;
/// The default cap on the hold, ticks (`--m-max` overrides it).
pub const DEFAULT_M_MAX: usize = 50;
/// The default position budget, m: the grid tolerance with the best median
/// ratio over the training seeds of the gust families.
pub const DEFAULT_TOL_POS_M: f64 = 0.0005;
/// The default attitude budget, rad (chosen with `DEFAULT_TOL_POS_M`).
pub const DEFAULT_TOL_ATT_RAD: f64 = 0.00075;

/// How long a quiet hold may be: the watchdog, which bounds every hold
/// (nothing is seen between samples, so it is what an onset may cost).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Watchdog {
    /// `(6 tol / ONSET_JERK)^(1/3)` for position and attitude, at most
    /// [`MAX_WATCH_S`] and `m_max` (the default, frozen on training seeds).
    #[default]
    Onset,
    /// `sqrt(2 tol_pos / a)`, at most `m_max`: an acceleration of `a`
    /// m/s^2 that starts, unseen, at a sample moves the vehicle by
    /// `a T^2 / 2`, the position budget, by the hold's end (issue 24's
    /// section 4: with `a` a family's largest gust, holds longer than 20
    /// ms in calm flight, which M_max above 10 then allows).
    Accel(f64),
}

/// See the module doc.
///
/// Reports `v = V(xi_k)` and `margin = 1 - (predicted error / budget)` of
/// the binding term over the chosen hold (NaN on fallback).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Adaptive {
    m_max: u32,
    dt: f64,
    tol_pos: f64,
    tol_att: f64,
    /// `2 K_p tol_pos` and `K_p tol_att`: the allowed `J tau`.
    budget_pos: f64,
    budget_att: f64,
    /// The watchdog hold, ticks (`<= m_max`).
    watch: u32,
    p2: [f64; 3],
    last_t: f64,
    j_pos: f64,
    j_att: f64,
    peak_pos: f64,
    peak_att: f64,
    /// When `peak_pos` / `peak_att` were last raised, s.
    peak_t_pos: f64,
    peak_t_att: f64,
    /// Since when the drift has bound every hold (NaN: the last hold was the watchdog's).
    busy_since: f64,
    /// Samples since `busy_since` (this one included).
    busy_n: u32,
    /// The steady interval, ticks (0: not locked).
    lock: u32,
    /// Samples taken beyond what periodic sampling at `lock` would have
    /// taken since the drift began to bind (never below 0): paid back with
    /// holds of `lock + 1`.
    debt: f64,
    /// Since when the drift rule has allowed a longer hold than `lock`, s (NaN: not now).
    longer_since: f64,
    /// Consecutive unlocked samples whose drift rule allowed the watchdog.
    quiet_run: u32,
}

/// The held drift peak: raised to `pred` (and its time to `t`) when
/// `pred` is above the decayed peak, set to `pred` after a step (`fast`,
/// keeping the peak's time), else decayed by `keep`.
#[inline]
fn hold_peak(peak: &mut f64, peak_t: &mut f64, pred: f64, fast: bool, keep: f64, t: f64) {
    if fast {
        *peak = pred;
    } else if pred >= *peak * keep {
        *peak = pred;
        *peak_t = t;
    } else {
        *peak *= keep;
    }
}

/// The hold that puts the next sample on the grid of `l` ticks from t = 0
/// (1..=l ticks): a periodic schedule of interval `l` samples the same ticks.
#[inline]
fn on_grid(t: f64, dt: f64, l: u32) -> u32 {
    let k = (t / dt).round() as u64;
    l - (k % u64::from(l)) as u32
}

#[inline]
fn norm3(a: f64, b: f64, c: f64) -> f64 {
    (a * a + b * b + c * c).sqrt()
}

impl Adaptive {
    /// `tol_pos` (m) and `tol_att` (rad) are the error budget, `m_max` the
    /// cap on the hold; `K_p = -k[0]` and `dT` come from `design`.
    pub fn new(design: &LinearDesign, m_max: usize, tol_pos: f64, tol_att: f64) -> Result<Self, DriftRateError> {
        Self::with_watchdog(design, m_max, tol_pos, tol_att, Watchdog::Onset)
    }

    /// As [`Adaptive::new`], with the quiet hold of `watchdog`.
    pub fn with_watchdog(
        design: &LinearDesign,
        m_max: usize,
        tol_pos: f64,
        tol_att: f64,
        watchdog: Watchdog,
    ) -> Result<Self, DriftRateError> {
        if !(1..=MAX_HORIZON).contains(&m_max) {
            return Err(DriftRateError::HorizonOutOfRange {
                m_max,
                max: MAX_HORIZON,
            });
        }
        for (name, value) in [("tol_pos", tol_pos), ("tol_att", tol_att)] {
            if !(value.is_finite() && value > 0.0) {
                return Err(DriftRateError::InvalidParameter {
                    name,
                    value,
                    need: "positive and finite",
                });
            }
        }
        let k_p = -design.k()[0];
        let dt = design.dt();
        let watch_s = match watchdog {
            Watchdog::Onset => (6.0 * tol_pos / ONSET_JERK)
                .cbrt()
                .min((6.0 * tol_att / ONSET_JERK).cbrt())
                .min(MAX_WATCH_S),
            Watchdog::Accel(a) => {
                if !(a.is_finite() && a > 0.0) {
                    return Err(DriftRateError::InvalidParameter {
                        name: "watch_accel",
                        value: a,
                        need: "positive and finite",
                    });
                }
                (2.0 * tol_pos / a).sqrt()
            }
        };
        let watch = if watch_s / dt >= m_max as f64 {
            m_max as u32
        } else {
            ((watch_s / dt + 1e-9).floor() as u32).max(1)
        };
        let p = design.p2();
        Ok(Self {
            m_max: m_max as u32,
            dt,
            tol_pos,
            tol_att,
            budget_pos: 2.0 * k_p * tol_pos,
            budget_att: k_p * tol_att,
            watch,
            p2: [p[(0, 0)], p[(0, 1)] + p[(1, 0)], p[(1, 1)]],
            last_t: f64::NAN,
            j_pos: 0.0,
            j_att: 0.0,
            peak_pos: 0.0,
            peak_att: 0.0,
            peak_t_pos: f64::NAN,
            peak_t_att: f64::NAN,
            busy_since: f64::NAN,
            busy_n: 0,
            quiet_run: 0,
            lock: 0,
            debt: 0.0,
            longer_since: f64::NAN,
        })
    }

    /// The longest hold when nothing drifts, ticks.
    pub fn watchdog_ticks(&self) -> u32 {
        self.watch
    }

    /// End the lock: no locked interval, no debt, no lengthening pending.
    fn unlock(&mut self) {
        self.lock = 0;
        self.debt = 0.0;
        self.longer_since = f64::NAN;
    }

    /// The binding term's predicted error over a hold of `m` ticks, in budgets.
    #[inline]
    fn used(&self, m: u32) -> f64 {
        let hold = f64::from(m) * self.dt;
        (self.peak_pos * hold / self.budget_pos).max(self.peak_att * hold / self.budget_att)
    }

    fn fallback(&mut self, v: f64) -> Decision {
        Decision {
            m: FALLBACK_TICKS.min(self.m_max),
            v,
            margin: f64::NAN,
        }
    }
}

impl TriggerPolicy for Adaptive {
    fn name(&self) -> &'static str {
        "adaptive"
    }

    fn decide(&mut self, input: &DecisionInput) -> Decision {
        let xi = &input.xi;
        let v = ErrorSums::from_xi(xi).quad(&self.p2);
        let elapsed = input.t - self.last_t;
        self.last_t = input.t;
        let r = &input.unmodelled_accel;
        // The first sample (elapsed NaN), a repeated time or a non-finite residual.
        if elapsed.is_nan() || elapsed <= 0.0 || !r.iter().all(|x| x.is_finite()) {
            self.j_pos = 0.0;
            self.j_att = 0.0;
            return self.fallback(v);
        }
        let e_pos = norm3(xi[6], xi[8], xi[10]);
        // Quaternion vector part: about half the angle.
        let e_att = 2.0 * norm3(xi[0], xi[2], xi[4]);
        let jp = norm3(r[3], r[4], r[5]) / elapsed;
        let jq = norm3(r[0], r[1], r[2]) / elapsed;
        // A drift that has bound every hold for SUSTAIN_S is continuous, not
        // a gust: hold its peak longer, so the hold settles to a steady
        // interval (periodic sampling is what such drift calls for).
        let memory = if input.t - self.busy_since > SUSTAIN_S {
            LONG_MEMORY_S
        } else {
            MEMORY_S
        };
        let keep = (-elapsed / memory).exp();
        let pred_p = jp + TREND * (jp - self.j_pos).max(0.0);
        let pred_q = jq + TREND * (jq - self.j_att).max(0.0);
        // A step (the paper helix's change of mass and inertia) shows as a
        // drift that halves or more per sample right after its peak; a
        // gust's drift changes smoothly over its length. Then the peak
        // follows the drift down instead of decaying over MEMORY_S, so a
        // step does not cost a tenth of a second of samples every tick.
        let fast_p = input.t - self.peak_t_pos <= STEP_WINDOW_S && jp <= STEP_FALL * self.j_pos;
        let fast_q = input.t - self.peak_t_att <= STEP_WINDOW_S && jq <= STEP_FALL * self.j_att;
        self.j_pos = jp;
        self.j_att = jq;
        hold_peak(&mut self.peak_pos, &mut self.peak_t_pos, pred_p, fast_p, keep, input.t);
        hold_peak(&mut self.peak_att, &mut self.peak_t_att, pred_q, fast_q, keep, input.t);
        if e_pos > FALLBACK_AT * self.tol_pos || e_att > FALLBACK_AT * self.tol_att {
            if !self.busy_since.is_nan() {
                self.busy_n += 1;
            }
            if self.lock > 1 {
                // Locked and far beyond the budget: the steady interval is too long.
                self.lock -= 1;
                self.debt = 0.0;
                return Decision {
                    m: self.lock,
                    v,
                    margin: f64::NAN,
                };
            }
            return self.fallback(v);
        }
        let tau = (self.budget_pos / self.peak_pos).min(self.budget_att / self.peak_att);
        let ticks = (tau / self.dt + 1e-9).floor();
        let m = if ticks >= f64::from(self.watch) {
            self.watch
        } else if ticks >= 1.0 {
            ticks as u32
        } else {
            1
        };
        // The drift binds while it would allow less than BIND_WATCHDOGS
        // watchdog holds (a budget loose enough to need longer holds than
        // the watchdog still sees a continuous drift as one).
        if ticks >= BIND_WATCHDOGS * f64::from(self.watch) {
            self.busy_since = f64::NAN;
            self.busy_n = 0;
        } else if self.busy_since.is_nan() {
            self.busy_since = input.t;
            self.busy_n = 1;
        } else {
            self.busy_n += 1;
        }
        let sustained = input.t - self.busy_since > SUSTAIN_S;
        let m = if !sustained {
            // Not (or no longer) a drift that keeps binding: the drift rule.
            self.unlock();
            self.quiet_run = if m == self.watch {
                self.quiet_run.saturating_add(1)
            } else {
                0
            };
            // Quiet flight: drift onto the watchdog's grid one tick per hold.
            if self.quiet_run > ALIGN_AFTER && m > 1 && on_grid(input.t, self.dt, m) != m {
                m - 1
            } else {
                m
            }
        } else if self.lock != 0 && m * YIELD_FALL <= self.lock && (jp >= STEP_JERK || jq >= STEP_JERK) {
            // A step under the lock (the plant changed: the paper helix's
            // mass and inertia at its onset): the interval locked on the
            // old drift says nothing about the new one. The drift rule
            // again, through the step's transient, and a lock formed afresh
            // once the new drift has bound for SUSTAIN_S (its debt counted
            // from here).
            self.unlock();
            self.busy_since = input.t;
            self.busy_n = 1;
            m
        } else {
            // A drift that keeps binding calls for periodic sampling: lock
            // the hold to a steady interval. The samples the drift rule
            // took beyond that interval since the drift began to bind are
            // a debt, paid back with holds one tick longer, so that the
            // flight as a whole needs no more samples than periodic
            // sampling at the interval.
            if self.lock == 0 {
                self.lock = m;
                let periodic = (input.t - self.busy_since) / (f64::from(m) * self.dt) + 1.0;
                self.debt = (f64::from(self.busy_n) - periodic).max(0.0);
                self.longer_since = f64::NAN;
            } else {
                self.debt = (self.debt + 1.0 - elapsed / (f64::from(self.lock) * self.dt)).max(0.0);
                // The drift rule has allowed a longer hold for a while: one tick longer.
                if m > self.lock && self.lock < self.m_max {
                    if self.longer_since.is_nan() {
                        self.longer_since = input.t;
                    } else if input.t - self.longer_since >= LENGTHEN_AFTER_S {
                        self.lock += 1;
                        self.debt = 0.0;
                        self.longer_since = f64::NAN;
                    }
                } else {
                    self.longer_since = f64::NAN;
                }
            }
            self.quiet_run = 0;
            if self.debt > DEBT_SLACK && self.lock < self.m_max {
                self.lock + 1
            } else {
                self.lock
            }
        };
        Decision {
            m,
            v,
            margin: 1.0 - self.used(m),
        }
    }

    fn m_max(&self) -> u32 {
        self.m_max
    }

    fn reset(&mut self) {
        self.last_t = f64::NAN;
        self.j_pos = 0.0;
        self.j_att = 0.0;
        self.peak_pos = 0.0;
        self.peak_att = 0.0;
        self.peak_t_pos = f64::NAN;
        self.peak_t_att = f64::NAN;
        self.busy_since = f64::NAN;
        self.busy_n = 0;
        self.unlock();
        self.quiet_run = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn input(t: f64, r_pos: f64) -> DecisionInput {
        let mut u = [0.0; 6];
        u[3] = r_pos;
        DecisionInput {
            t,
            xi: [0.0; 12],
            unmodelled_accel: u,
        }
    }

    #[test]
    fn an_acceleration_watchdog_holds_while_an_unseen_gust_stays_in_the_budget() {
        let d = LinearDesign::default();
        // 2 x 1 mm / 0.8 m/s^2 = (50 ms)^2: 25 ticks of 2 ms.
        let w = |tol: f64, m_max| {
            Adaptive::with_watchdog(&d, m_max, tol, tol * 1.5, Watchdog::Accel(0.8))
                .unwrap()
                .watchdog_ticks()
        };
        assert_eq!(w(0.001, 50), 25);
        assert_eq!(w(0.004, 50), 50, "100 ms: 50 ticks");
        assert_eq!(w(0.004, 25), 25, "at most M_max");
        assert!(w(0.001, 50) > Adaptive::new(&d, 50, 0.001, 0.0015).unwrap().watchdog_ticks());
        for a in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(
                Adaptive::with_watchdog(&d, 50, 0.001, 0.0015, Watchdog::Accel(a)).is_err(),
                "{a}"
            );
        }
    }

    #[test]
    fn quiet_holds_the_watchdog_and_the_watchdog_follows_the_budget() {
        let d = LinearDesign::default();
        let tight = Adaptive::new(&d, 64, 0.0005, 0.00075).unwrap();
        let loose = Adaptive::new(&d, 64, 0.004, 0.006).unwrap();
        // (6 * 0.5 mm / 300)^(1/3) = 21.5 ms and 8x the budget 2x that,
        // both capped at MAX_WATCH_S = 20 ms; a budget 8x tighter halves it.
        assert_eq!(tight.watchdog_ticks(), 10);
        assert_eq!(loose.watchdog_ticks(), 10);
        assert_eq!(Adaptive::new(&d, 64, 0.0000625, 0.0001).unwrap().watchdog_ticks(), 5);
        assert_eq!(
            Adaptive::new(&d, 64, 1.0, 1.0).unwrap().watchdog_ticks(),
            10,
            "capped by MAX_WATCH_S"
        );
        let mut p = Adaptive::new(&d, 5, 0.0005, 0.00075).unwrap();
        assert_eq!(p.watchdog_ticks(), 5);
        assert_eq!(p.decide(&input(0.0, 0.0)).m, FALLBACK_TICKS, "no estimate yet");
        assert_eq!(p.decide(&input(0.002, 0.0)).m, 5);
    }

    #[test]
    fn a_growing_drift_shortens_the_hold_and_its_peak_decays() {
        let d = LinearDesign::default();
        let mut p = Adaptive::new(&d, 50, 0.001, 0.0015).unwrap();
        p.decide(&input(0.0, 0.0));
        assert_eq!(p.decide(&input(0.02, 0.0)).m, p.watchdog_ticks());
        // J = 0.02 / 0.02 = 1 m/s^3, growing from 0: predicted 2 m/s^3,
        // hold 2 * 6.3 * 0.001 / 2 = 6.3 ms = 3 ticks.
        assert_eq!(p.decide(&input(0.04, 0.02)).m, 3);
        // The same drift again: no growth, but the peak is held.
        let m2 = p.decide(&input(0.046, 0.006)).m;
        assert!(m2 <= 4, "{m2}");
        // Long quiet: the peak decays and the hold returns to the watchdog.
        let mut t = 0.046;
        let mut m = m2;
        for _ in 0..200 {
            t += f64::from(m) * 0.002;
            m = p.decide(&input(t, 0.0)).m;
        }
        assert_eq!(m, p.watchdog_ticks());
    }

    /// A drift that binds every hold for longer than SUSTAIN_S is held
    /// with the long memory: after one strong sample the hold stays short
    /// for about LONG_MEMORY_S instead of MEMORY_S. A gust-length burst
    /// keeps the short memory.
    #[test]
    fn a_sustained_drift_is_held_longer_than_a_burst() {
        let d = LinearDesign::default();
        // Steady drift J = 1 m/s^3 (hold 3 ticks at 1 mm) for `busy` s, then
        // one sample at J = 3, then quiet: ticks until the hold is back to
        // the watchdog.
        let recovery = |busy: f64| {
            let mut p = Adaptive::new(&d, 50, 0.001, 0.0015).unwrap();
            p.decide(&input(0.0, 0.0));
            let mut t = 0.002;
            let mut m = p.decide(&input(t, 0.0)).m;
            while t < busy {
                t += f64::from(m) * 0.002;
                m = p.decide(&input(t, 1.0 * f64::from(m) * 0.002)).m;
                assert!(m < p.watchdog_ticks());
            }
            t += f64::from(m) * 0.002;
            m = p.decide(&input(t, 3.0 * f64::from(m) * 0.002)).m;
            let start = t;
            while m < p.watchdog_ticks() {
                t += f64::from(m) * 0.002;
                // The drift falls to 0 over 0.1 s (smoothly: not a step).
                let j = (3.0 * (1.0 - (t - start) / 0.1)).max(0.0);
                m = p.decide(&input(t, j * f64::from(m) * 0.002)).m;
            }
            t - start
        };
        let burst = recovery(0.5 * SUSTAIN_S);
        let sustained = recovery(2.0 * SUSTAIN_S);
        // The peak 3 (x2 with the trend) decays to the watchdog's 1.26 m/s^3:
        // about 1.6 memory times after the drift has gone.
        assert!(burst < 0.1 + 3.0 * MEMORY_S, "{burst}");
        assert!(sustained > 0.5 * LONG_MEMORY_S, "{sustained}");
    }

    /// Flies `p` from `t0` to `until` with the drift `j(t)` (m/s^3; the
    /// residual over a hold is `j * hold`), returning each sample's time
    /// and hold.
    fn fly(p: &mut Adaptive, t0: f64, until: f64, j: impl Fn(f64) -> f64) -> Vec<(f64, u32)> {
        let mut t = t0;
        let mut m = p.decide(&input(t, 0.0)).m;
        let mut holds = vec![(t, m)];
        while t < until {
            let hold = f64::from(m) * 0.002;
            t += hold;
            m = p.decide(&input(t, j(t) * hold)).m;
            holds.push((t, m));
        }
        holds
    }

    /// A continuous, oscillating drift (the paper helix's swinging mass):
    /// the drift rule alone follows the oscillation (holds of 3 to 10 ticks
    /// at 1 mm); once it has bound for SUSTAIN_S the policy is periodic,
    /// at one steady interval (plus one while paying back samples).
    #[test]
    fn a_continuously_drifting_flight_settles_on_a_steady_interval() {
        let d = LinearDesign::default();
        let drift = |t: f64| 1.2 * (1.0 + 0.6 * (2.2 * t).sin());
        let mut p = Adaptive::new(&d, 50, 0.001, 0.0015).unwrap();
        let h = fly(&mut p, 0.0, 20.0, drift);
        let late: Vec<u32> = h.iter().filter(|&&(t, _)| t > 10.0).map(|&(_, m)| m).collect();
        let (lo, hi) = (*late.iter().min().unwrap(), *late.iter().max().unwrap());
        assert!(hi - lo <= 1, "holds {lo}..={hi} after 10 s: {h:?}");
        assert!(lo >= 2, "{h:?}");
        // The drift rule alone (no lock: a burst memory and no sustain) varies.
        let early: Vec<u32> = h.iter().filter(|&&(t, _)| t < SUSTAIN_S).map(|&(_, m)| m).collect();
        let spread = early.iter().max().unwrap() - early.iter().min().unwrap();
        assert!(spread >= 2, "{early:?}");
    }

    /// A step (a residual that halves every tick after a jump), then a
    /// continuous drift: over the whole drifting flight the policy takes no
    /// more samples than periodic sampling at the interval it settles on.
    #[test]
    fn never_more_samples_than_periodic_at_the_interval_it_settles_on() {
        let d = LinearDesign::default();
        for (tol, j) in [(0.001, 1.0), (0.004, 2.0), (0.016, 12.0), (0.002, 6.0)] {
            let mut p = Adaptive::new(&d, 50, tol, 1.5 * tol).unwrap();
            // Quiet until 1 s, the step at 1 s (a transient falling to 0.4
            // a tick, from 200 m/s^3), the drift j from then on.
            let drift = |t: f64| {
                if t < 1.0 {
                    0.0
                } else {
                    j + 200.0 * 0.4f64.powf((t - 1.0) / 0.002)
                }
            };
            let h = fly(&mut p, 0.0, 15.0, drift);
            let settled = h.last().unwrap().1;
            let n = h.iter().filter(|&&(t, _)| t >= 1.0).count() as f64;
            let periodic = 14.0 / (f64::from(settled) * 0.002);
            // Within the half sample of debt left and the first sample's rounding.
            assert!(
                n <= periodic + 2.0,
                "tol {tol}: {n} samples, periodic every {settled}: {periodic}"
            );
            // And it settles where the drift rule puts the budget: 2 K_p tol / j.
            let rule = (2.0 * 6.3 * tol / j / 0.002 + 1e-9)
                .floor()
                .min(f64::from(p.watchdog_ticks())) as u32;
            assert!(settled == rule || settled == rule + 1, "tol {tol}: {settled} vs {rule}");
        }
    }

    /// A step's transient (the drift halves per sample right after its
    /// peak) releases the peak at once; a gust's smooth drift does not: at
    /// its crest, where the drift is near zero, the hold stays short.
    #[test]
    fn a_steps_transient_releases_the_peak_a_gusts_crest_does_not() {
        let d = LinearDesign::default();
        let mut p = Adaptive::new(&d, 50, 0.001, 0.0015).unwrap();
        let step = |t: f64| {
            if t < 1.0 {
                0.0
            } else {
                0.3 + 300.0 * 0.4f64.powf((t - 1.0) / 0.002)
            }
        };
        let h = fly(&mut p, 0.0, 1.2, step);
        // 0.3 m/s^3 alone allows 42 ticks: the watchdog's 10 within 11 samples
        // of the step (or one tick less while the quiet holds re-align, ALIGN_AFTER).
        let after: Vec<u32> = h.iter().filter(|&&(t, _)| t >= 1.0).map(|&(_, m)| m).collect();
        assert!(after.iter().skip(11).all(|&m| m + 1 >= p.watchdog_ticks()), "{after:?}");
        // A half-sine gust of 0.25 s and 0.8 m/s^2 from 1 s: drift pi A / L cos(...).
        let mut p = Adaptive::new(&d, 50, 0.001, 0.0015).unwrap();
        let gust = |t: f64| {
            let x = (t - 1.0) / 0.25;
            if (0.0..1.0).contains(&x) {
                (std::f64::consts::PI * 0.8 / 0.25 * (std::f64::consts::PI * x).cos()).abs()
            } else {
                0.0
            }
        };
        let h = fly(&mut p, 0.0, 1.25, gust);
        // At the crest (1.125 s) the drift is near zero; the peak, decaying
        // over MEMORY_S from 10 m/s^3, still allows less than the watchdog.
        let crest: Vec<u32> = h
            .iter()
            .filter(|&&(t, _)| (1.1..1.13).contains(&t))
            .map(|&(_, m)| m)
            .collect();
        assert!(
            !crest.is_empty() && crest.iter().all(|&m| m < p.watchdog_ticks()),
            "{h:?}"
        );
    }

    /// A locked interval lengthens by one tick once the drift rule has
    /// allowed longer holds for LENGTHEN_AFTER_S, and the lock ends with
    /// the drift.
    #[test]
    fn the_lock_follows_a_weaker_drift_up_and_ends_with_it() {
        let d = LinearDesign::default();
        let mut p = Adaptive::new(&d, 50, 0.001, 0.0015).unwrap();
        // 1.05 m/s^3: 2 * 6.3 * 1 mm / 1.05 = 12 ms, 6 ticks; from 4 s
        // 0.75 m/s^3: 8 ticks; from 12 s none.
        let drift = |t: f64| {
            if t < 4.0 {
                1.05
            } else if t < 12.0 {
                0.75
            } else {
                0.0
            }
        };
        let h = fly(&mut p, 0.0, 14.0, drift);
        let at = |a: f64, b: f64| -> Vec<u32> {
            h.iter()
                .filter(|&&(t, _)| (a..b).contains(&t))
                .map(|&(_, m)| m)
                .collect()
        };
        assert!(at(2.0, 4.0).iter().all(|&m| m == 6), "{:?}", at(2.0, 4.0));
        let later = at(6.5, 12.0);
        assert!(later.iter().all(|&m| m == 7 || m == 8), "{later:?}");
        assert!(later.contains(&8), "{later:?}");
        assert!(at(13.0, 14.0).iter().all(|&m| m == p.watchdog_ticks()));
    }

    /// A lock set on one drift (the rotor drag before the paper helix's
    /// onset) yields to a step under it: the hold follows the drift rule
    /// at the first sample after the step, instead of holding the old
    /// interval until the error is beyond FALLBACK_AT budgets. A gust's
    /// drift asking for as short a hold (below STEP_JERK) does not unlock.
    #[test]
    fn a_lock_yields_to_a_step_not_to_a_gust() {
        let d = LinearDesign::default();
        // 1.05 m/s^3 from the start: locked at 6 ticks at 1 mm (see
        // the_lock_follows_a_weaker_drift_up_and_ends_with_it).
        let locked_then = |extra: &dyn Fn(f64) -> f64| {
            let mut p = Adaptive::new(&d, 50, 0.001, 0.0015).unwrap();
            let h = fly(&mut p, 0.0, 4.5, |t| 1.05 + extra(t));
            assert!(
                h.iter()
                    .filter(|&&(t, _)| (2.0..3.0).contains(&t))
                    .all(|&(_, m)| m == 6),
                "{h:?}"
            );
            h.into_iter().filter(|&(t, _)| t >= 3.0).collect::<Vec<_>>()
        };
        // A step at 3 s: a transient from 300 m/s^3 falling to 0.4 a tick.
        let step = locked_then(&|t| {
            if t < 3.0 {
                0.0
            } else {
                300.0 * 0.4f64.powf((t - 3.0) / 0.002)
            }
        });
        assert!(step[0].1 <= 2, "the first sample after the step: {step:?}");
        // A gust from 3 s: a half-sine of 0.5 s and 0.8 m/s^2, drift up to 5 m/s^3.
        let gust = locked_then(&|t| {
            let x = (t - 3.0) / 0.5;
            if (0.0..1.0).contains(&x) {
                (std::f64::consts::PI * 0.8 / 0.5 * (std::f64::consts::PI * x).cos()).abs()
            } else {
                0.0
            }
        });
        assert!(
            gust.iter().filter(|&&(t, _)| t < 3.5).all(|&(_, m)| m >= 6),
            "the lock holds through the gust: {gust:?}"
        );
    }

    /// Quiet flight from an off-grid start: after ALIGN_AFTER watchdog
    /// holds the policy shortens each by one tick (never more) until its
    /// samples fall on multiples of the watchdog, then holds it exactly:
    /// the ticks a periodic schedule at the watchdog samples.
    #[test]
    fn quiet_holds_drift_onto_the_watchdogs_grid_one_tick_at_a_time() {
        let d = LinearDesign::default();
        let mut p = Adaptive::new(&d, 50, 0.001, 0.0015).unwrap();
        let w = p.watchdog_ticks();
        let h = fly(&mut p, 0.006, 2.0, |_| 0.0); // tick 3: off the grid
        let holds: Vec<u32> = h.iter().skip(1).map(|&(_, m)| m).collect();
        assert!(holds.iter().all(|&m| m == w || m == w - 1), "{holds:?}");
        let shortened = holds.iter().filter(|&&m| m == w - 1).count() as u32;
        assert!(shortened >= 1 && shortened < w, "{holds:?}");
        let late: Vec<u64> = h
            .iter()
            .filter(|&&(t, _)| t > 1.0)
            .map(|&(t, _)| (t / 0.002).round() as u64)
            .collect();
        assert!(
            !late.is_empty() && late.iter().all(|k| k % u64::from(w) == 0),
            "{late:?}"
        );
    }

    #[test]
    fn unreliable_estimates_fall_back_to_periodic() {
        let d = LinearDesign::default();
        let mut p = Adaptive::new(&d, 50, 0.001, 0.0015).unwrap();
        p.decide(&input(0.0, 0.0));
        assert!(p.decide(&input(0.002, 0.0)).m > 1);
        assert_eq!(p.decide(&input(0.1, f64::NAN)).m, FALLBACK_TICKS);
        assert_eq!(p.decide(&input(0.1, 0.0)).m, FALLBACK_TICKS, "time did not advance");
        // An error beyond the budget: sample until it is back.
        let mut big = input(0.2, 0.0);
        big.xi[6] = 0.01;
        assert_eq!(p.decide(&big).m, FALLBACK_TICKS);
        assert!(p.decide(&input(0.3, 0.0)).m > 1);
    }

    #[test]
    fn bad_parameters_are_refused() {
        let d = LinearDesign::default();
        assert!(Adaptive::new(&d, 0, 0.001, 0.001).is_err());
        assert!(Adaptive::new(&d, MAX_HORIZON + 1, 0.001, 0.001).is_err());
        assert!(Adaptive::new(&d, 10, 0.0, 0.001).is_err());
        assert!(Adaptive::new(&d, 10, 0.001, f64::INFINITY).is_err());
        assert!(Adaptive::new(&d, 10, 0.001, 0.001).is_ok());
    }
}
