"""trainer_node: offline training as a node: bi-level IRL (`mode: irl`) or AIRL with TD-MPC (`mode: airl`).

mode irl: reads demonstration bag folders, trains the cost named by `cost` through the learned dynamics, and
writes atomic checkpoints to `output` (.safetensors). Every IrlConfig field is a parameter; plus demos,
held_out, calibration (string arrays), keypoints, dynamics.
mode airl: trains the TD-MPC agent in the simulator (in process) on the AIRL reward, as `./visirl train airl`:
every AirlConfig field is a parameter; plus demos, keypoints, output (a folder), name (file stem), and agent,
discriminator, actions, sim (FIELD=VALUE string arrays of TdmpcConfig, DiscriminatorConfig, ActionConfig,
SimConfig).
Both publish /visirl/training_progress (visirl_msgs/TrainingProgress) while they train. Stopping the node
(Ctrl-C, SIGTERM) checkpoints where it is; starting it again with the same parameters resumes there.
exit_when_done: shut the node down when training has finished. The mode is read first; only its parameters are
declared.
"""

from __future__ import annotations

import threading
import traceback
from collections.abc import Callable
from pathlib import Path

import rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from visirl_msgs.msg import Metric, TrainingProgress
from visirl_learning.config import IrlConfig
from visirl_ros.params import declare, declare_config, freeze_parameters, warn_unknown_overrides
from visirl_ros.node import main_for


class TrainerNode(Node):
    def __init__(self, **node_kwargs) -> None:
        super().__init__("trainer_node", **node_kwargs)
        self.mode = str(declare(self, "mode", "irl", "'irl' (bi-level IRL of a cost) or 'airl' (AIRL with TD-MPC)"))
        if self.mode not in ("irl", "airl"):
            raise ValueError(f"trainer_node: mode must be 'irl' or 'airl', got {self.mode!r}")
        self.stop = threading.Event()
        self.done = threading.Event()
        self.result: dict | None = None
        self.error: str | None = None
        self.pub = self.create_publisher(TrainingProgress, "/visirl/training_progress",
                                         QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        if self.mode == "airl":
            self._setup_airl()
            return
        self.config = declare_config(self, IrlConfig)
        self.demos = [str(d) for d in declare(self, "demos", [""], "demonstration folders (./visirl demos)") if d]
        self.held_out = [str(d) for d in declare(self, "held_out", [""], "held-out demonstration folders") if d]
        self.calibration = [str(d) for d in declare(self, "calibration", [""], "episode folders calibrating the "
                                                    "task_frame cube locator (e.g. exploration data)") if d]
        self.keypoints = str(declare(self, "keypoints", "", "keypoint checkpoint"))
        self.dynamics_path = str(declare(self, "dynamics", "", "dynamics checkpoint"))
        self.output = str(declare(self, "output", "", "cost checkpoint to write (.safetensors)"))
        self.exit_when_done = bool(declare(self, "exit_when_done", True, "shut the node down after training"))
        warn_unknown_overrides(self)
        freeze_parameters(self)
        missing = [n for n, v in (("demos", self.demos), ("keypoints", self.keypoints),
                                  ("dynamics", self.dynamics_path), ("output", self.output)) if not v]
        if missing:
            raise ValueError(f"trainer_node: set the parameter(s) {', '.join(missing)}")
        from visirl_dynamics.data import load_sequences
        from visirl_dynamics.train import load_dynamics
        from visirl_dynamics.data import make_demo_batch

        note = lambda text: self.get_logger().info(text)  # noqa: E731
        self.dynamics = load_dynamics(self.dynamics_path)
        self.batch = make_demo_batch(load_sequences(self.demos, self.keypoints, progress=False), log=note)
        self.held = (make_demo_batch(load_sequences(self.held_out, self.keypoints, progress=False), log=note)
                     if self.held_out else None)
        self.calib = (make_demo_batch(load_sequences(self.calibration, self.keypoints, progress=False),
                                      log=lambda _t: None) if self.calibration else None)
        self.worker = threading.Thread(target=self._run_training, args=(self._train, _irl_outcome), name="irl",
                                       daemon=True)
        self.get_logger().info(f"trainer_node: irl:{self.config.cost}, {self.config.iterations} iterations on "
                               f"{len(self.batch.names)} demos -> {self.output}")
        self.worker.start()

    def _setup_airl(self) -> None:
        import dataclasses

        from visirl_description.actions import ActionConfig
        from visirl_learning.agent_env import ObservationConfig, panda_setup
        from visirl_learning.airl import AirlConfig
        from visirl_learning.discriminator import DiscriminatorConfig
        from visirl_learning.tdmpc import TdmpcConfig
        from visirl_compute.configs import from_mapping, parse_assignments

        self.config = declare_config(self, AirlConfig)
        self.demos = [str(d) for d in declare(self, "demos", [""], "demonstration folders (./visirl demos)") if d]
        self.keypoints = str(declare(self, "keypoints", "", "keypoint checkpoint"))
        self.output = str(declare(self, "output", "", "output folder (NAME.safetensors, NAME.json, NAME_curves.png)"))
        self.name = str(declare(self, "name", "airl", "file stem of the agent checkpoint"))
        lists = {k: [str(v) for v in declare(self, k, [""], f"{cls} fields, FIELD=VALUE") if v]
                 for k, cls in (("agent", "TdmpcConfig"), ("discriminator", "DiscriminatorConfig"),
                                ("actions", "ActionConfig"), ("observation", "ObservationConfig"),
                                ("sim", "SimConfig"))}
        self.exit_when_done = bool(declare(self, "exit_when_done", True, "shut the node down after training"))
        warn_unknown_overrides(self)
        freeze_parameters(self)
        missing = [n for n, v in (("demos", self.demos), ("keypoints", self.keypoints), ("output", self.output))
                   if not v]
        if missing:
            raise ValueError(f"trainer_node: set the parameter(s) {', '.join(missing)}")
        self.agent_cfg = from_mapping(TdmpcConfig, parse_assignments(lists["agent"], "agent"))
        self.disc_cfg = from_mapping(DiscriminatorConfig, {"discount": self.agent_cfg.discount,
                                                           **parse_assignments(lists["discriminator"], "discriminator")})
        action_cfg = from_mapping(ActionConfig, parse_assignments(lists["actions"], "actions"))
        self.make_env, self.demo_eps, actions, self.meta = panda_setup(
            self.demos, self.keypoints, action_cfg, self.config.episode_steps, parse_assignments(lists["sim"], "sim"),
            progress=False, obs_cfg=from_mapping(ObservationConfig, parse_assignments(lists["observation"], "observation")))
        self.action_dict = dataclasses.asdict(actions.cfg)
        self.worker = threading.Thread(target=self._run_training, args=(self._train_airl, _airl_outcome),
                                       name="airl", daemon=True)
        budget = f"{self.config.minutes:g} min" if self.config.minutes else f"{self.config.steps} decisions"
        self.get_logger().info(f"trainer_node: airl (reward {self.config.reward}), {budget}, "
                               f"{len(self.demo_eps['obs'])} demonstration episodes -> {self.output}/{self.name}.safetensors")
        self.worker.start()

    def _train_airl(self) -> dict:
        from visirl_learning.airl import train_airl

        return train_airl(self.make_env, self.demo_eps, Path(self.output), self.config, self.agent_cfg, self.disc_cfg,
                          self.action_dict, self.meta, progress=False, name=self.name,
                          log=lambda t: self.get_logger().info(t), on_progress=self.publish,
                          should_stop=self.stop.is_set)

    def _train(self) -> dict:
        from visirl_learning.irl import train_irl

        return train_irl(self.dynamics, self.batch, Path(self.output), self.config, held_out=self.held,
                         calibration=self.calib, progress=False, on_progress=self.publish,
                         should_stop=self.stop.is_set)

    def _run_training(self, train: Callable[[], dict], outcome: Callable[[dict, bool], str]) -> None:
        """The worker: train() into self.result and the line outcome(result, stopped) logged; a bad file or data
        is one error line (self.error); then done, and the node shuts down (exit_when_done) unless stopped."""
        try:
            self.result = train()
            self.get_logger().info(outcome(self.result, self.stop.is_set()))
        except Exception as exc:  # a bad file or data: one error line, the node ends
            self.error = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            self.get_logger().error(f"trainer_node: training failed: {self.error}")
            self.get_logger().debug(traceback.format_exc())
        finally:
            self.done.set()
            if self.exit_when_done and not self.stop.is_set():
                rclpy.try_shutdown(context=self.context)

    def publish(self, step: int, total: int, loss: float, metrics: dict) -> None:
        if not self.context.ok():
            return
        stage = f"irl:{self.config.cost}" if self.mode == "irl" else f"airl:{self.config.reward}"
        msg = TrainingProgress(stage=stage, iteration=int(step), total=int(total),
                               loss=float(loss), metrics=[Metric(name=k, value=float(v)) for k, v in metrics.items()])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.pub.publish(msg)

    def destroy_node(self) -> bool:
        self.stop.set()  # the worker checkpoints at its current iteration and returns
        self.worker.join(timeout=60)
        return super().destroy_node()


_STOPPED = "trainer_node: stopped; checkpoint written, a restart resumes"


def _irl_outcome(result: dict, stopped: bool) -> str:
    if stopped and result.get("final_loss") is None:
        return _STOPPED
    return f"trainer_node: done, IRL loss {result['initial_loss']:.4f} -> {result['final_loss']:.4f}"


def _airl_outcome(result: dict, stopped: bool) -> str:
    if result.get("stopped"):
        return _STOPPED
    last = result["evals"][-1] if result["evals"] else {}
    return (f"trainer_node: done, {result['step']} decisions, success {last.get('successes', '-')}/"
            f"{last.get('episodes', '-')} on the evaluation seeds")


main = main_for(TrainerNode)
