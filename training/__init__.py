"""DQN for the supervisory policy: the paper's deep Q-learning (Mnih et al.) on the batched hand-over env.

Uniform experience replay (`replay`), a target network copied every C updates, epsilon-greedy with
exponential decay, Adam and the squared TD loss of the paper's eq. (L_i) (`dqn`), stepping the batched
env so that many tasks advance per network update (`episodes`, `train`). The networks are Table I's
(`networks`): architecture a `5-64-2M` (one network per final arm, trained side by side in a spawned
process each where there are two cores: `arms`), architecture b `7-512-512-(2M+2)`, or with pretraining
the parallel network of Fig. 5. Hyperparameters are one frozen dataclass (`hyperparams`) read from
`configs/*.toml`: `paper_*` follow Table I (values the paper does not give marked "ours"), `improved_*`
add switches (the relative encoding, action masking, double DQN, Huber loss, n-step returns, hindsight
replay, a refining stage), each of which the file can turn off; `finetune_*` fine-tune a checkpoint in
the stochastic mode. A run (`run`) is written beside its destination and moved into place when complete
(`run_folder`); its checkpoint is `policy.pt` beside `policy.json` (`policy`). A decision and training
run on one torch thread (`dualarm_sim.threads`).

It imports `dualarm_sim` (the base, the task, the envs, the experiments' evaluation and bench), never `hardware`.
"""
