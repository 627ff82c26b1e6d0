"""The DDP expert as a policy on MyBotArm-v0: episode cost J by mode and reset noise.

Prints, for ``reset_noise_scale`` 0 (the paper task, which must give the DDP optimum's J)
and each noise level of ``--noise``, the mean and standard deviation of J (eq. 7, minus the
return) over ``--seeds`` reset seeds for the open-loop, closed-loop and MPC experts
(:class:`agents.expert.DDPExpert`), the same seeds for every mode, and the per-seed optimum
("optimum": one converged DDP solve from each noisy start, an MPC that plans once with up to
100 iterations); then the MPC re-plan times and the wall time of each row.

Run from the repository root: ``python benchmarks/bench_expert.py [--seeds 10]``.
"""

from __future__ import annotations

import argparse
import statistics
import time

from mybot.agents.evaluation import evaluate_policy_cost
from mybot.agents.expert import EXPERT_MODES, DDPExpert
from mybot.planning.plan import plan

ENV_ID = "mybot_env:MyBotArm-v0"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10, help="episodes per mode and noise")
    parser.add_argument("--noise", type=float, nargs="+", default=[0.01, 0.05])
    parser.add_argument("--replan-every", type=int, default=10, help="MPC re-plan period")
    parser.add_argument("--mpc-iterations", type=int, default=3, help="MPC solver iterations")
    args = parser.parse_args()

    optimum = plan()
    print(f"DDP optimum of the paper task (default iLQR): J = {optimum.cost:.12g}")
    print(f"{'noise':>6} {'mode':<12} {'seeds':>5} {'mean J':>14} {'std J':>12} {'wall s':>7}")
    replan_times: list[float] = []
    for noise in [0.0, *args.noise]:
        env_kwargs = {"reset_noise_scale": noise}
        seeds = range(1) if noise == 0.0 else range(args.seeds)
        variants = {mode: (args.replan_every, args.mpc_iterations) for mode in EXPERT_MODES}
        variants["optimum"] = (optimum.U.shape[0], 100)
        for label, (replan_every, iterations) in variants.items():
            expert = DDPExpert(
                ENV_ID,
                mode="mpc" if label == "optimum" else label,
                replan_every=replan_every,
                mpc_iterations=iterations,
                env_kwargs=env_kwargs,
            )
            start = time.perf_counter()
            result = evaluate_policy_cost(expert, ENV_ID, seeds, env_kwargs)
            wall = time.perf_counter() - start
            expert.close()
            if label == "mpc":
                replan_times += [record.seconds for record in expert.solves if not record.nominal]
            print(
                f"{noise:>6g} {label:<12} {len(seeds):>5} {result.mean('cost'):>14.9g} "
                f"{result.std('cost'):>12.3g} {wall:>7.2f}"
            )
            if noise == 0.0:
                gap = abs(result.mean("cost") - optimum.cost) / optimum.cost
                print(f"{'':>6} {'':<12} relative gap to the DDP optimum: {gap:.2e}")
    print(
        f"MPC re-plans (every {args.replan_every} steps, at most {args.mpc_iterations} "
        f"iterations): {len(replan_times)}, mean {statistics.mean(replan_times) * 1e3:.1f} ms, "
        f"max {max(replan_times) * 1e3:.1f} ms"
    )


if __name__ == "__main__":
    main()
