//! The device application end to end: a trained basis uploaded over the framed link into A/B
//! flash, tasks sent as messages, and the robot (the plant, with slip) driven one action per
//! tick. Every scenario also checks that no tick ran more solver passes or read more link
//! bytes than its budget.

use firmware_sim::app::{App, Budget};
use firmware_sim::flash::SimFlash;
use firmware_sim::frame;
use firmware_sim::protocol::{NackReason, Reply, ReplyBody, Request, RequestBody};
use firmware_sim::sim::plant::GridPlant;
use firmware_sim::sim::rig::{Rig, RigError};
use firmware_sim::sim::wire::Wire;
use psm_core::SolverConfig;
use psm_integration::{fourrooms, fourrooms_slip, Fixture};
use psm_train::world::grid::GridWorld;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

const K: usize = 32;
/// Bytes the simulated line buffers each way.
const WIRE: usize = 4096;
/// Flash pages (4 KiB each): two 1 MiB slots.
const PAGES: usize = 512;

type Bench<'w> = Rig<SimFlash, GridPlant<'w>, K, WIRE>;

fn blank_flash() -> SimFlash {
    SimFlash::new(4096, PAGES).unwrap()
}

fn bench<'w>(world: &'w GridWorld, flash: SimFlash, wire: Wire<WIRE>, seed: u64) -> Bench<'w> {
    bench_with(world, flash, wire, seed, Budget::DEFAULT)
}

fn bench_with<'w>(
    world: &'w GridWorld,
    flash: SimFlash,
    wire: Wire<WIRE>,
    seed: u64,
    budget: Budget,
) -> Bench<'w> {
    let map = &world.map;
    let plant = GridPlant::new(
        map.width,
        map.height,
        &map.walls,
        world.slip,
        map.cells[0],
        seed,
    );
    let app = App::boot(flash, SolverConfig::DEFAULT, budget);
    Rig::new(app, wire, plant)
}

/// Ticks enough for one solve at the default budget, with room to spare.
fn solve_ticks() -> u32 {
    solve_ticks_at(Budget::DEFAULT.passes)
}

/// Ticks enough for one solve at `passes` passes per tick, with room to spare.
fn solve_ticks_at(passes: u32) -> u32 {
    SolverConfig::DEFAULT.max_passes.div_ceil(passes) + 10
}

/// Runs the robot from `start` until it stands on `goal` or `horizon` ticks pass; the ticks used.
fn drive(
    rig: &mut Bench<'_>,
    world: &GridWorld,
    start: usize,
    goal: usize,
    horizon: usize,
) -> Option<usize> {
    rig.plant.reset(world.map.cells[start]);
    let target = world.map.cells[goal];
    let target = (target.0 as u16, target.1 as u16);
    for step in 0..=horizon {
        if rig.plant.sense() == target {
            return Some(step);
        }
        rig.tick();
    }
    None
}

fn assert_budgets(rig: &Bench<'_>) {
    let stats = rig.stats();
    assert!(stats.max_passes <= Budget::DEFAULT.passes, "{stats:?}");
    assert!(
        stats.max_link_bytes <= Budget::DEFAULT.link_bytes,
        "{stats:?}"
    );
    assert!(
        stats.max_verified_bytes <= Budget::DEFAULT.verify_bytes,
        "{stats:?}"
    );
}

fn uploaded<'w>(fx: &'w Fixture, id: u32) -> Bench<'w> {
    let mut rig = bench(&fx.world, blank_flash(), Wire::new(), 1);
    rig.upload(id, &fx.trained.artifact).unwrap();
    assert_eq!(rig.app.status().basis_id, Some(id));
    rig
}

#[test]
fn robot_with_slip_reaches_each_goal_of_a_task_sequence() {
    let fx = fourrooms_slip();
    let world = &fx.world;
    let n = world.n_states();
    let mut rig = uploaded(fx, 7);
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let (mut episodes, mut reached, mut steps, mut shortest) = (0, 0, 0, 0);
    for (task_id, goal) in [0, n / 3, 2 * n / 3, n - 1].into_iter().enumerate() {
        rig.set_task(task_id as u32, &[(goal as u16, 1.0)]).unwrap();
        assert!(rig.wait_solved(solve_ticks()), "task {task_id} not solved");
        let distance = world.distances_to(&[goal]);
        for _ in 0..10 {
            let start = rng.random_range(0..n);
            let d = distance[start].unwrap();
            episodes += 1;
            if let Some(t) = drive(&mut rig, world, start, goal, 3 * d + 10) {
                reached += 1;
                steps += t;
                shortest += d;
            }
        }
    }
    let rate = reached as f64 / episodes as f64;
    let ratio = steps as f64 / shortest.max(1) as f64;
    eprintln!(
        "fourrooms slip 0.2 over the link: {reached}/{episodes} reached, steps {:.2}x the shortest path, {:?}",
        ratio,
        rig.stats()
    );
    assert!(rate >= 0.9, "success {rate}");
    assert!(ratio <= 1.6, "steps ratio {ratio}");
    assert_budgets(&rig);
}

#[test]
fn a_task_switch_mid_solve_and_mid_episode_ends_at_the_last_goal() {
    let fx = fourrooms();
    let world = &fx.world;
    let n = world.n_states();
    // Four passes per tick, so that a solve (about 30 passes) spans several ticks.
    let slow = Budget {
        passes: 4,
        ..Budget::DEFAULT
    };
    let mut rig = bench_with(world, blank_flash(), Wire::new(), 1, slow);
    rig.upload(1, &fx.trained.artifact).unwrap();
    let (a, b, c) = (0, n / 2, n - 1);
    rig.set_task(1, &[(a as u16, 1.0)]).unwrap();
    assert!(rig.wait_solved(solve_ticks_at(slow.passes)));
    let weights_a = *rig.app.controller().weights().unwrap();
    // Start walking toward A from the far corner, then switch to B after a few steps.
    rig.plant.reset(world.map.cells[c]);
    for _ in 0..3 {
        assert!(rig.tick().solved);
    }
    rig.set_task(2, &[(b as u16, 1.0)]).unwrap();
    // While B is solving, the robot keeps acting on A's weights.
    let tick = rig.tick();
    assert!(!tick.solved);
    assert_eq!(rig.app.controller().weights(), Some(&weights_a));
    // Mid-solve, switch again to C; it is solved from a warm start and the robot gets there.
    rig.set_task(3, &[(c as u16, 1.0)]).unwrap();
    assert_eq!(rig.app.task().map(|(id, _)| id), Some(3));
    assert!(rig.wait_solved(solve_ticks_at(slow.passes)));
    assert_ne!(rig.app.controller().weights(), Some(&weights_a));
    let target = world.map.cells[c];
    let far = world
        .distances_to(&[c])
        .into_iter()
        .flatten()
        .max()
        .unwrap();
    let mut arrived = false;
    for _ in 0..2 * far {
        if rig.plant.sense() == (target.0 as u16, target.1 as u16) {
            arrived = true;
            break;
        }
        rig.tick();
    }
    assert!(arrived, "robot at {:?}, goal {target:?}", rig.plant.sense());
    assert_budgets(&rig);
    assert!(rig.stats().max_passes <= slow.passes, "{:?}", rig.stats());
}

#[test]
fn link_corruption_at_one_percent_never_applies_a_corrupted_frame() {
    let fx = fourrooms();
    let world = &fx.world;
    let n = world.n_states();
    let mut rig = bench(world, blank_flash(), Wire::noisy(10_000, 5), 3);
    rig.upload(9, &fx.trained.artifact).unwrap();
    // The activated basis is bit for bit the one sent.
    assert_eq!(
        rig.app.storage().active_bytes(),
        Some(&fx.trained.artifact[..])
    );
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    for task_id in 0..6u32 {
        let rewards: Vec<(u16, f32)> = (0..rng.random_range(1..4))
            .map(|_| (rng.random_range(0..n as u16), rng.random_range(0.1f32..1.0)))
            .collect();
        rig.set_task(task_id, &rewards).unwrap();
        let (id, applied) = rig.app.task().unwrap();
        assert_eq!((id, applied), (task_id, &rewards[..]));
    }
    let stats = rig.stats();
    eprintln!(
        "1% byte corruption: {} frames sent ({} corrupted, {} retransmissions), {} unreadable replies, {} bytes corrupted",
        stats.frames_sent,
        stats.corrupted_frames_sent,
        stats.retransmissions,
        stats.unreadable_replies,
        rig.wire.corrupted()
    );
    assert!(stats.frames_sent >= 10_000, "{stats:?}");
    assert!(
        stats.corrupted_frames_sent >= stats.frames_sent / 4,
        "{stats:?}"
    );
    assert_eq!(rig.app.status().basis_id, Some(9));
    assert!(rig.wait_solved(solve_ticks()));
    assert_budgets(&rig);
}

#[test]
fn power_cut_during_an_upload_reboots_into_the_old_basis_then_the_upload_succeeds() {
    let (old, new) = (fourrooms(), fourrooms_slip());
    let world = &old.world;
    let goal = world.n_states() - 1;
    let start = 0;
    let d = world.distances_to(&[goal])[start].unwrap();
    let rig = uploaded(old, 1);
    let base_ops = rig.app.storage().flash().ops();
    // Cut the power a third of the way into the new basis's chunks, then reboot.
    let chunks = new.trained.artifact.len() as u64 / 4 / 3;
    let mut flash = rig.app.into_flash();
    flash.cut_power_after(chunks);
    let app = App::<_, K>::boot(flash, SolverConfig::DEFAULT, Budget::DEFAULT);
    let mut rig = Rig::new(app, Wire::<WIRE>::new(), rig.plant);
    assert!(matches!(
        rig.upload(2, &new.trained.artifact),
        Err(RigError::Nack(NackReason::Flash))
    ));
    let mut flash = rig.app.into_flash();
    assert!(flash.ops() > base_ops);
    flash.restore_power();
    let app = App::<_, K>::boot(flash, SolverConfig::DEFAULT, Budget::DEFAULT);
    let mut rig = Rig::new(app, Wire::<WIRE>::new(), rig.plant);
    // The device answers the link, on the old basis, and still reaches a goal with it.
    match rig.exchange(RequestBody::Status).unwrap() {
        ReplyBody::Status(status) => assert_eq!(status.basis_id, Some(1)),
        other => panic!("{other:?}"),
    }
    rig.set_task(1, &[(goal as u16, 1.0)]).unwrap();
    assert!(rig.wait_solved(solve_ticks()));
    assert_eq!(
        drive(&mut rig, world, start, goal, 2 * d).map(|_| ()),
        Some(())
    );
    rig.upload(2, &new.trained.artifact).unwrap();
    assert_eq!(rig.app.status().basis_id, Some(2));
    assert_eq!(
        rig.app.storage().active_bytes(),
        Some(&new.trained.artifact[..])
    );
    // The task in progress is solved again on the new basis.
    assert!(rig.wait_solved(solve_ticks()));
    assert_budgets(&rig);
}

/// A request with a reward list longer than the device accepts (the real one caps it at 64).
#[derive(Serialize)]
struct OversizedRequest {
    seq: u16,
    body: OversizedBody,
}

#[derive(Serialize)]
enum OversizedBody {
    SetTask {
        task_id: u32,
        rewards: Vec<(u16, f32)>,
    },
}

/// Sends one hand-made frame and returns the device's reply to it (no retransmission: the
/// line is clean).
fn raw_exchange<T: Serialize>(rig: &mut Bench<'_>, message: &T) -> Reply {
    let mut buf = vec![0u8; 2048];
    let len = frame::encode(message, &mut buf).unwrap();
    rig.wire.host_send(&buf[..len]);
    let mut replies = frame::Deframer::<1024>::new();
    for _ in 0..10 {
        rig.tick();
        while let Some(byte) = rig.wire.host_read() {
            if let Some(Ok(payload)) = replies.push(byte) {
                return frame::decode::<Reply>(payload).unwrap();
            }
        }
    }
    panic!("no reply");
}

#[test]
fn malformed_or_duplicate_requests_change_nothing() {
    let fx = fourrooms();
    let world = &fx.world;
    let n = world.n_states() as u16;
    let mut rig = uploaded(fx, 4);
    rig.set_task(1, &[(3, 1.0)]).unwrap();
    assert!(rig.wait_solved(solve_ticks()));
    let weights = *rig.app.controller().weights().unwrap();
    let nacked = |rig: &mut Bench<'_>, rewards: &[(u16, f32)]| {
        let body = RequestBody::SetTask {
            task_id: 99,
            rewards: heapless::Vec::from_slice(rewards).unwrap(),
        };
        rig.exchange(body).unwrap()
    };
    for bad in [
        vec![(2, f32::NAN)],
        vec![(n, 1.0)],
        vec![(2, f32::INFINITY)],
        vec![(2, 1.0e9)],
        vec![],
    ] {
        assert_eq!(
            nacked(&mut rig, &bad),
            ReplyBody::Nack(NackReason::BadTask),
            "{bad:?}"
        );
    }
    // Too many entries cannot even be decoded.
    let oversized = OversizedRequest {
        seq: 40_000,
        body: OversizedBody::SetTask {
            task_id: 98,
            rewards: (0..65).map(|c| (c, 0.5)).collect(),
        },
    };
    assert_eq!(
        raw_exchange(&mut rig, &oversized).body,
        ReplyBody::Nack(NackReason::Malformed)
    );
    assert_eq!(rig.app.controller().weights(), Some(&weights));
    assert_eq!(rig.app.task().map(|(id, _)| id), Some(1));
    // A retransmitted request (same seq) is answered again but not applied again: the task
    // it set is solved once, and the repeat does not restart the solve.
    let duplicate = Request {
        seq: 40_001,
        body: RequestBody::SetTask {
            task_id: 2,
            rewards: heapless::Vec::from_slice(&[(5, 1.0)]).unwrap(),
        },
    };
    assert_eq!(raw_exchange(&mut rig, &duplicate).body, ReplyBody::Ack);
    assert!(rig.wait_solved(solve_ticks()));
    let weights = *rig.app.controller().weights().unwrap();
    assert_eq!(raw_exchange(&mut rig, &duplicate).body, ReplyBody::Ack);
    assert!(rig.app.controller().is_solved());
    // A chunk with no upload, or out of order, is refused.
    let chunk = |offset| RequestBody::Chunk {
        offset,
        data: heapless::Vec::from_slice(&[0u8; 16]).unwrap(),
    };
    assert_eq!(
        rig.exchange(chunk(0)).unwrap(),
        ReplyBody::Nack(NackReason::NoUpload)
    );
    let len = fx.trained.artifact.len() as u32;
    let crc = psm_core::crc32(&fx.trained.artifact);
    assert_eq!(
        rig.exchange(RequestBody::BeginUpload {
            basis_id: 5,
            len,
            crc
        })
        .unwrap(),
        ReplyBody::Ack
    );
    assert_eq!(
        rig.exchange(chunk(128)).unwrap(),
        ReplyBody::Nack(NackReason::OutOfOrder { expected: 0 })
    );
    assert_eq!(
        rig.exchange(RequestBody::Commit).unwrap(),
        ReplyBody::Nack(NackReason::OutOfOrder { expected: 0 })
    );
    // None of it touched the task, the weights or the basis in use.
    assert_eq!(rig.app.task().map(|(id, _)| id), Some(2));
    assert_eq!(rig.app.controller().weights(), Some(&weights));
    assert!(rig.app.controller().is_solved());
    assert_eq!(rig.app.status().basis_id, Some(4));
    assert_budgets(&rig);
}
