//! The ROS-timed camera (MODEL.md section 10): rate limit, snapping, the
//! controller's tick ratio, the lagged alternating senses, the action from
//! the sensed orientation, config validation, and the ideal timing against
//! `SimulatedWorld`.

use aif_scene::*;
use proptest::prelude::*;

/// A red sphere ahead, slightly off-centre, so every camera turn changes the
/// image.
const SPHERE: [f64; 3] = [4.0, 0.4, 1.3];

fn inner(noise_variance: f64, seed: u64) -> SimulatedWorld {
    let mut w = SimulatedWorld::new(Scene::paper(), noise_variance, seed).unwrap();
    w.set_object_position(0, SPHERE).unwrap();
    w
}

/// A per-axis controller whose orientation message carries the pose after
/// the tick's move, at 0.05 rad per tick: the timing most tests below take
/// apart (the reference's own is [`RosTiming::default`]).
fn per_axis() -> RosTiming {
    RosTiming {
        max_step_rad: 0.05,
        controller: ControllerPath::PerAxis,
        orientation_message: OrientationMessage::AfterMove,
        ..RosTiming::default()
    }
}

fn timed(timing: RosTiming) -> RosTimedWorld<SimulatedWorld> {
    RosTimedWorld::new(inner(0.0, 1), timing).unwrap()
}

fn bits(o: Orientation) -> [u64; 2] {
    [o.pitch_deg.to_bits(), o.yaw_deg.to_bits()]
}

fn render(w: &RosTimedWorld<SimulatedWorld>) -> Vec<f32> {
    w.inner().scene().render_image(w.orientation()).unwrap()
}

/// Steps (refresh) until the camera reaches its desired orientation;
/// returns the per-tick moves of each axis. With `steps_per_tick = 1` each
/// step is a tick.
fn ticks_to_reach(w: &mut RosTimedWorld<SimulatedWorld>) -> Vec<[f64; 2]> {
    let mut moves = Vec::new();
    while bits(w.orientation()) != bits(w.desired()) {
        let before = w.orientation();
        w.refresh().unwrap();
        let after = w.orientation();
        moves.push([
            after.pitch_deg - before.pitch_deg,
            after.yaw_deg - before.yaw_deg,
        ]);
        assert!(moves.len() < 10_000, "the camera never reached its goal");
    }
    moves
}

#[test]
fn a_large_turn_takes_ceil_error_over_max_step_ticks() {
    for (max_step_rad, goal) in [
        (0.05, [0.0, 20.0]),
        (0.05, [-13.7, 0.0]),
        (0.02, [6.3, -31.9]),
        (0.1, [44.0, 2.5]),
    ] {
        let timing = RosTiming {
            steps_per_tick: 1,
            sense_period: 1,
            max_step_rad,
            snap_deg: 1.0,
            ..per_axis()
        };
        let mut w = timed(timing);
        w.refresh().unwrap(); // step 0: the camera is where it wants to be
        assert_eq!(bits(w.orientation()), [0, 0]);
        w.act(goal, 1.0).unwrap(); // desired = sensed (0) + goal
        assert_eq!(w.desired().pitch_deg, goal[0]);
        assert_eq!(w.desired().yaw_deg, goal[1]);
        let moves = ticks_to_reach(&mut w);
        let step = max_step_rad.to_degrees();
        let expected = goal
            .iter()
            .map(|e| (e.abs() / step).ceil() as usize)
            .max()
            .unwrap();
        assert_eq!(
            moves.len(),
            expected,
            "max_step {max_step_rad}, goal {goal:?}"
        );
        // Each axis moves by a full step toward its goal until it is within
        // a step (or the snap), then lands on it.
        for axis in 0..2 {
            let full = (goal[axis].abs() / step).ceil() as usize;
            for (k, m) in moves.iter().enumerate() {
                let m = m[axis];
                if k + 1 < full {
                    assert!(
                        (m - step.copysign(goal[axis])).abs() < 1e-9,
                        "axis {axis} tick {k}: moved {m}, step {step}"
                    );
                } else if k + 1 > full {
                    assert_eq!(m, 0.0, "axis {axis} moved after reaching its goal");
                } else {
                    assert!(m.abs() <= step + 1e-9);
                }
            }
        }
        assert_eq!(bits(w.orientation()), bits(w.desired()));
    }
}

#[test]
fn within_the_snap_a_tick_lands_on_the_goal_and_outside_it_steps() {
    // A step (0.005 rad = 0.2865 deg) smaller than the snap (1 deg).
    let timing = RosTiming {
        steps_per_tick: 1,
        sense_period: 1,
        max_step_rad: 0.005,
        snap_deg: 1.0,
        ..per_axis()
    };
    let step = timing.max_step_deg();
    // 0.9 deg: inside the snap, one tick lands exactly on it.
    let mut w = timed(timing);
    w.refresh().unwrap();
    w.act([0.9, -0.95], 1.0).unwrap();
    w.refresh().unwrap();
    assert_eq!(bits(w.orientation()), bits(w.desired()));
    assert_eq!(w.orientation().pitch_deg, 0.9);
    // 1.1 deg: outside the snap, a tick moves one step only; the snap
    // catches it once within 1 deg: 1.1 - 0.2865 = 0.8135.
    let mut w = timed(timing);
    w.refresh().unwrap();
    w.act([1.1, 0.0], 1.0).unwrap();
    w.refresh().unwrap();
    assert!((w.orientation().pitch_deg - step).abs() < 1e-12);
    assert_eq!(w.orientation().yaw_deg, 0.0);
    w.refresh().unwrap();
    assert_eq!(w.orientation().pitch_deg, 1.1, "snapped on the second tick");
    // snap_deg 0: no snap; a 1.1 deg error takes ceil(1.1 / step) = 4 ticks.
    let mut w = timed(RosTiming {
        snap_deg: 0.0,
        ..timing
    });
    w.refresh().unwrap();
    w.act([1.1, 0.0], 1.0).unwrap();
    assert_eq!(ticks_to_reach(&mut w).len(), (1.1 / step).ceil() as usize);
}

#[test]
fn the_camera_moves_only_on_controller_ticks() {
    for steps_per_tick in [1, 2, 3, 5] {
        let timing = RosTiming {
            steps_per_tick,
            sense_period: 1,
            ..per_axis()
        };
        let mut w = timed(timing);
        w.refresh().unwrap(); // step 0
        w.act([0.0, 80.0], 1.0).unwrap();
        let mut moved_on = Vec::new();
        for k in 1..=20u64 {
            let before = w.orientation();
            w.refresh().unwrap();
            if bits(w.orientation()) != bits(before) {
                moved_on.push(k);
            }
        }
        let expected: Vec<u64> = (1..=20u64)
            .filter(|k| k % steps_per_tick as u64 == 0)
            .collect();
        assert_eq!(moved_on, expected, "steps_per_tick {steps_per_tick}");
        // 80 deg needs 28 ticks of 0.05 rad: not reached in 20 steps, so
        // the camera moved on every tick, a full step each.
        let ticks = expected.len() as f64;
        let yaw = w.orientation().yaw_deg;
        assert!((yaw - ticks * timing.max_step_deg()).abs() < 1e-9, "{yaw}");
    }
}

#[test]
fn each_sense_refreshes_only_on_its_steps() {
    for sense_period in [1usize, 2, 3] {
        let timing = RosTiming {
            steps_per_tick: 1,
            sense_period,
            ..per_axis()
        };
        let mut w = timed(timing);
        let p = sense_period as u64;
        w.refresh().unwrap(); // step 0: both senses
        assert_eq!(w.senses().unwrap().image, render(&w).as_slice());
        assert_eq!(bits(w.senses().unwrap().camera), bits(w.orientation()));
        // Desired yaw far away: the camera turns every step, so every image
        // and orientation differs from the last.
        w.act([0.0, 30.0], 1.0).unwrap();
        let mut last_image = w.senses().unwrap().image.to_vec();
        let mut last_camera = w.senses().unwrap().camera;
        let (mut images, mut cameras) = (0, 0);
        for k in 1..=9u64 {
            w.refresh().unwrap();
            let truth = render(&w);
            let s = w.senses().unwrap();
            let image_due = k % p == 0;
            let camera_due = k % p == 1 % p;
            if image_due {
                assert_eq!(s.image, truth.as_slice(), "period {p} step {k}: image");
                assert_ne!(s.image, last_image.as_slice(), "the camera did not move");
                images += 1;
            } else {
                assert_eq!(
                    s.image,
                    last_image.as_slice(),
                    "period {p} step {k}: stale image"
                );
                assert_ne!(s.image, truth.as_slice());
            }
            if camera_due {
                assert_eq!(bits(s.camera), bits(w.orientation()), "period {p} step {k}");
                cameras += 1;
            } else {
                assert_eq!(bits(s.camera), bits(last_camera), "period {p} step {k}");
                assert_ne!(bits(s.camera), bits(w.orientation()));
            }
            last_image = s.image.to_vec();
            last_camera = s.camera;
        }
        assert_eq!(images, 9 / sense_period);
        assert!(cameras >= 9 / sense_period);
    }
}

#[test]
fn ticks_and_images_come_on_even_steps_and_orientations_on_odd_ones() {
    // Ticks on even steps; the image on even steps (just after the tick),
    // the orientation on odd steps.
    let mut w = timed(per_axis());
    w.refresh().unwrap(); // step 0
    w.act([0.0, 25.0], 1.0).unwrap();
    w.refresh().unwrap(); // step 1: no tick, orientation latched (still 0)
    assert_eq!(w.orientation().yaw_deg, 0.0);
    w.refresh().unwrap(); // step 2: tick, image latched, orientation lags
    let step = per_axis().max_step_deg();
    assert!((w.orientation().yaw_deg - step).abs() < 1e-12);
    assert_eq!(w.senses().unwrap().image, render(&w).as_slice());
    assert_eq!(w.senses().unwrap().camera.yaw_deg, 0.0);
    w.refresh().unwrap(); // step 3: no tick, orientation caught up
    assert_eq!(bits(w.senses().unwrap().camera), bits(w.orientation()));
}

#[test]
fn the_action_starts_from_the_sensed_orientation_with_the_inner_noise() {
    let timing = RosTiming {
        steps_per_tick: 1,
        sense_period: 2,
        ..per_axis()
    };
    let mut w = RosTimedWorld::new(inner(ACTION_NOISE_VARIANCE, 9), timing).unwrap();
    w.refresh().unwrap(); // step 0
    w.act([-10.0, 10.0], 1.0).unwrap();
    w.refresh().unwrap(); // step 1: moved, orientation latched
    w.refresh().unwrap(); // step 2: moved again, orientation lags
    let sensed = w.senses().unwrap().camera;
    assert_ne!(sensed.pitch_deg, w.orientation().pitch_deg);
    assert_ne!(sensed.yaw_deg, w.orientation().yaw_deg);
    // The noise act draws is the next draw of the inner world's generator.
    let mut probe = w.inner().clone();
    let [n0, n1] = probe.draw_action_noise();
    assert!(n0 != 0.0 && n1 != 0.0);
    let (a, dt) = ([0.3, -0.7], 0.4);
    w.act(a, dt).unwrap();
    assert_eq!(
        bits(w.desired()),
        bits(Orientation {
            pitch_deg: sensed.pitch_deg + dt * (a[0] + n0),
            yaw_deg: sensed.yaw_deg + dt * (a[1] + n1),
        })
    );
    // ... and it is consumed: the next act draws the one after.
    let [m0, _] = probe.draw_action_noise();
    w.act([0.0, 0.0], 1.0).unwrap();
    assert_eq!(w.desired().pitch_deg, sensed.pitch_deg + m0);
    // The cue is not lagged.
    w.set_cue(Cue::at(0.25, -0.5)).unwrap();
    assert_eq!(w.senses().unwrap().cue, Cue::at(0.25, -0.5));
}

#[test]
fn before_any_refresh_there_are_no_senses_and_sense_latches_without_time() {
    let mut w = timed(per_axis());
    assert!(w.senses().is_none());
    let image = w.sense().unwrap().image.to_vec();
    assert_eq!(image, render(&w));
    assert_eq!(w.steps(), 0, "sense() does not advance time");
    w.refresh().unwrap();
    assert_eq!(w.steps(), 1);
}

fn field_error(timing: RosTiming) -> String {
    let e = timing.validate().unwrap_err().to_string();
    let w = RosTimedWorld::new(inner(0.0, 1), timing).unwrap_err();
    assert_eq!(w.to_string(), e, "new() validates the timing");
    e
}

#[test]
fn config_errors_name_their_field() {
    let ok = RosTiming::default();
    ok.validate().unwrap();
    RosTiming::ideal().validate().unwrap();
    RosTiming {
        snap_deg: 0.0,
        ..ok
    }
    .validate()
    .unwrap();
    assert_eq!(
        (
            ok.steps_per_tick,
            ok.max_step_rad,
            ok.snap_deg,
            ok.sense_period,
            ok.controller,
            ok.orientation_message
        ),
        (
            2,
            0.025,
            1.0,
            2,
            ControllerPath::AlongDirection,
            OrientationMessage::BeforeMove
        )
    );
    let e = field_error(RosTiming {
        steps_per_tick: 0,
        ..ok
    });
    assert!(e.contains("steps_per_tick"), "{e}");
    let e = field_error(RosTiming {
        sense_period: 0,
        ..ok
    });
    assert!(e.contains("sense_period"), "{e}");
    for bad in [0.0, -0.05, f64::NAN, f64::INFINITY] {
        let e = field_error(RosTiming {
            max_step_rad: bad,
            ..ok
        });
        assert!(e.contains("max_step_rad"), "{e}");
    }
    for bad in [-1e-9, f64::NAN, f64::INFINITY] {
        let e = field_error(RosTiming {
            snap_deg: bad,
            ..ok
        });
        assert!(e.contains("snap_deg"), "{e}");
    }
}

#[test]
fn config_deserializes_with_defaults_and_refuses_unknown_fields() {
    use serde::de::value::{Error, MapDeserializer};
    use serde::Deserialize;
    let parse = |pairs: Vec<(&'static str, u64)>| {
        RosTiming::deserialize(MapDeserializer::<_, Error>::new(pairs.into_iter()))
    };
    let t = parse(vec![("steps_per_tick", 3), ("snap_deg", 2)]).unwrap();
    assert_eq!(
        t,
        RosTiming {
            steps_per_tick: 3,
            snap_deg: 2.0,
            ..RosTiming::default()
        }
    );
    assert_eq!(parse(vec![]).unwrap(), RosTiming::default());
    let e = parse(vec![("sense_perod", 2)]).unwrap_err().to_string();
    assert!(e.contains("sense_perod"), "{e}");
}

#[test]
fn camera_errors_are_refused() {
    let mut w = timed(RosTiming::default());
    assert!(w.act([f64::NAN, 0.0], 0.4).is_err());
    assert!(w.act([0.0, 0.0], -1.0).is_err());
    assert!(w.act([f64::MAX, 0.0], 4.0).is_err(), "non-finite goal");
    assert!(w.set_object_position(3, SPHERE).is_err());
}

/// A random action sequence: `(a, dt)` per step.
fn actions() -> impl Strategy<Value = Vec<([f64; 2], f64)>> {
    prop::collection::vec(
        ((-40.0..40.0f64, -40.0..40.0f64), 0.0..1.0f64).prop_map(|((p, y), dt)| ([p, y], dt)),
        1..40,
    )
}

proptest! {
    #![proptest_config(aif_testkit::proptest_config(48))]

    /// Whatever the timing and the actions, a tick moves each axis by at
    /// most `max_step` unless it snaps (lands exactly on the goal from
    /// within `snap_deg`, which can be farther than a step only when
    /// `snap_deg > max_step`, as in the ideal timing; in the reference's,
    /// 1 deg < 0.05 rad, never); between ticks the camera does not move.
    #[test]
    fn the_camera_never_moves_more_than_max_step_per_tick(
        steps_per_tick in 1usize..4,
        sense_period in 1usize..4,
        max_step_rad in 0.001..0.2f64,
        snap_deg in 0.0..3.0f64,
        seed in 0u64..1000,
        actions in actions(),
    ) {
        let timing = RosTiming { steps_per_tick, sense_period, max_step_rad, snap_deg, ..per_axis() };
        let inner = SimulatedWorld::new(Scene::paper(), ACTION_NOISE_VARIANCE, seed).unwrap();
        let mut w = RosTimedWorld::new(inner, timing).unwrap();
        let step = timing.max_step_deg();
        for (k, (a, dt)) in actions.iter().enumerate() {
            let before = w.orientation();
            let goal = w.desired();
            w.refresh().unwrap();
            let after = w.orientation();
            let axes = [
                (before.pitch_deg, after.pitch_deg, goal.pitch_deg),
                (before.yaw_deg, after.yaw_deg, goal.yaw_deg),
            ];
            for (axis, (b, n, g)) in axes.into_iter().enumerate() {
                let d = n - b;
                if k % steps_per_tick != 0 {
                    prop_assert_eq!(n.to_bits(), b.to_bits(), "step {} is no tick", k);
                } else if d.abs() > step + 1e-9 {
                    // Only a snap moves farther than a step.
                    prop_assert!((g - b).abs() <= snap_deg && n == g,
                        "step {k} axis {axis}: moved {d} > {step} without a snap");
                } else {
                    // Toward the goal, never past it.
                    prop_assert!(d * (g - b) >= 0.0 && (n - g).abs() <= (b - g).abs(),
                        "step {k} axis {axis}: {b} -> {n}, goal {g}");
                }
            }
            w.act(*a, *dt).unwrap();
        }
    }

    /// In the reference's regime (`snap_deg <= max_step`) no tick moves an
    /// axis more than `max_step`.
    #[test]
    fn with_snap_below_the_step_no_tick_exceeds_it(
        steps_per_tick in 1usize..4,
        max_step_rad in 0.02..0.2f64,
        snap_fraction in 0.0..1.0f64,
        seed in 0u64..1000,
        actions in actions(),
    ) {
        let snap_deg = snap_fraction * max_step_rad.to_degrees();
        let timing = RosTiming { steps_per_tick, sense_period: 2, max_step_rad, snap_deg, ..per_axis() };
        let inner = SimulatedWorld::new(Scene::paper(), ACTION_NOISE_VARIANCE, seed).unwrap();
        let mut w = RosTimedWorld::new(inner, timing).unwrap();
        let limit = timing.max_step_deg() + 1e-9;
        for (k, (a, dt)) in actions.iter().enumerate() {
            let before = w.orientation();
            w.refresh().unwrap();
            let after = w.orientation();
            let d = [after.pitch_deg - before.pitch_deg, after.yaw_deg - before.yaw_deg];
            prop_assert!(d[0].abs() <= limit && d[1].abs() <= limit, "step {k}: {d:?}");
            w.act(*a, *dt).unwrap();
        }
    }

    /// The ideal timing gives the bits of `SimulatedWorld`: orientation,
    /// sensed orientation and image at every step of a random action
    /// sequence with action noise.
    #[test]
    fn the_ideal_timing_is_the_simulated_world(seed in 0u64..1000, actions in actions()) {
        let mut plain = inner(ACTION_NOISE_VARIANCE, seed);
        let mut w = RosTimedWorld::new(inner(ACTION_NOISE_VARIANCE, seed), RosTiming::ideal())
            .unwrap();
        for (k, (a, dt)) in actions.iter().enumerate() {
            if k == 5 {
                plain.set_object_position(0, [4.0, -0.8, 0.6]).unwrap();
                StagedWorld::set_object_position(&mut w, 0, [4.0, -0.8, 0.6]).unwrap();
            }
            plain.refresh().unwrap();
            w.refresh().unwrap();
            let (p, t) = (plain.senses().unwrap(), w.senses().unwrap());
            prop_assert_eq!(bits(p.camera), bits(t.camera), "step {}", k);
            prop_assert_eq!(bits(plain.orientation()), bits(w.orientation()));
            prop_assert!(
                p.image.iter().zip(t.image).all(|(x, y)| x.to_bits() == y.to_bits()),
                "step {}: images differ", k
            );
            plain.act(*a, *dt).unwrap();
            w.act(*a, *dt).unwrap();
        }
    }
}

#[test]
fn the_reference_controller_steps_along_the_direction_and_snaps_in_norm() {
    // Steps per tick 1 and senses every step, to look at the controller alone.
    let timing = RosTiming {
        steps_per_tick: 1,
        sense_period: 1,
        orientation_message: OrientationMessage::AfterMove,
        ..RosTiming::default()
    };
    let step = timing.max_step_deg();
    let mut w = timed(timing);
    w.refresh().unwrap();
    // A goal 3 steps and a bit away along (3, 4) / 5: each tick moves the
    // norm of one step along that unit direction, both axes at once.
    let goal = 3.2 * step;
    w.act([goal * 0.6, goal * 0.8], 1.0).unwrap();
    let moves = ticks_to_reach(&mut w);
    for m in &moves[..3] {
        assert!(
            (m[0] - 0.6 * step).abs() < 1e-12 && (m[1] - 0.8 * step).abs() < 1e-12,
            "{m:?}"
        );
    }
    // The last tick snaps: 0.2 steps (0.29 deg) is within 1 deg in norm.
    assert_eq!(moves.len(), 4, "{moves:?}");
    assert_eq!(bits(w.orientation()), bits(w.desired()));
    // A goal 1.2 deg away (each axis 0.85 deg, within 1 deg per axis but not
    // in norm) is overshot: the tick moves a whole step (1.43 deg) toward it,
    // and the next tick, now 0.23 deg away, snaps back.
    let start = w.orientation();
    let d = 1.2 / 2f64.sqrt();
    w.act([d, d], 1.0).unwrap();
    w.refresh().unwrap();
    let moved = w.orientation();
    let travelled = (moved.pitch_deg - start.pitch_deg).hypot(moved.yaw_deg - start.yaw_deg);
    assert!(
        (travelled - step).abs() < 1e-9,
        "moved {travelled}, a step is {step}"
    );
    w.refresh().unwrap();
    assert_eq!(bits(w.orientation()), bits(w.desired()), "snapped back");
    // Snapped, it stops: later ticks leave the camera alone.
    let rest = w.orientation();
    w.refresh().unwrap();
    assert_eq!(bits(w.orientation()), bits(rest));
}

#[test]
fn the_reference_orientation_message_is_the_pose_before_the_tick() {
    let timing = RosTiming::default();
    let step = timing.max_step_deg();
    let mut w = timed(timing);
    w.refresh().unwrap(); // step 0: tick (nothing to do), both senses
    w.act([0.0, 30.0], 1.0).unwrap();
    w.refresh().unwrap(); // step 1: no tick; orientation latched: 0
    w.refresh().unwrap(); // step 2: tick publishes 0, then moves a step
    assert!((w.orientation().yaw_deg - step).abs() < 1e-12);
    w.refresh().unwrap(); // step 3: the orientation latched is the published 0
    assert_eq!(w.senses().unwrap().camera.yaw_deg, 0.0);
    w.refresh().unwrap(); // step 4: tick publishes one step, moves to two
    w.refresh().unwrap(); // step 5
    assert!((w.senses().unwrap().camera.yaw_deg - step).abs() < 1e-12);
    assert!((w.orientation().yaw_deg - 2.0 * step).abs() < 1e-12);
    // With the message after the move, step 5 would read two steps.
    let mut fresh = timed(RosTiming {
        orientation_message: OrientationMessage::AfterMove,
        ..timing
    });
    fresh.refresh().unwrap();
    fresh.act([0.0, 30.0], 1.0).unwrap();
    for _ in 0..5 {
        fresh.refresh().unwrap();
    }
    assert!((fresh.senses().unwrap().camera.yaw_deg - 2.0 * step).abs() < 1e-12);
}

#[test]
fn under_the_reference_timing_a_saturated_agent_turns_at_half_its_command() {
    // An agent that commands `dt a` = 0.8 deg per step on one axis from its
    // sensed orientation: the lagged message makes every second tick find
    // the camera already at the goal, so the camera turns 0.8 deg per two
    // ticks, 0.2 deg per agent step, not the 0.4 of a fresh message.
    for (message, per_step) in [
        (OrientationMessage::BeforeMove, 0.2),
        (OrientationMessage::AfterMove, 0.4),
    ] {
        let mut w = timed(RosTiming {
            orientation_message: message,
            ..RosTiming::default()
        });
        let steps = 400;
        for _ in 0..steps {
            w.refresh().unwrap();
            w.act([0.0, 2.0], 0.4).unwrap();
        }
        let rate = w.orientation().yaw_deg / steps as f64;
        assert!(
            (rate - per_step).abs() < 0.01,
            "{message:?}: {rate} deg per step"
        );
    }
}
