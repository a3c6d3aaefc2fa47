"""``exotraj transfer``: a trained model on a new device, zero-shot, fine-tuned and from scratch
per minutes of adaptation data (:mod:`exotraj.evaluation.transfer`)."""

from __future__ import annotations

import sys
from pathlib import Path

from exotraj.errors import ConfigError


def cmd_transfer(args) -> int:
    from exotraj.commands.options import _TRAIN_FIELDS, csv_list, seed_list, train_config
    from exotraj.evaluation import transfer as T

    if args.set or args.obs_steps is not None:
        raise ConfigError("transfer trains the source's architecture and timing: --set and --obs-steps are not "
                          f"accepted (got {args.set or ['--obs-steps ' + str(args.obs_steps)]})")
    adapt, test = csv_list(args.adapt_subjects), csv_list(args.test_subjects)
    cfg = T.TransferConfig(adapt_minutes=tuple(csv_list(args.adapt_minutes)), split=args.split,
                           test_fraction=args.test_fraction, gap_s=args.gap_s, val_fraction=args.val_fraction,
                           stride=args.stride, max_windows=args.max_windows, freeze_encoder=args.freeze_encoder,
                           refit_normalization=args.refit_normalization, finetune_lr=args.finetune_lr,
                           val_block_s=args.val_block_s, refit_toward_parent=args.refit_head_toward_parent,
                           l2sp=args.l2sp, rehearsal=args.rehearsal, replay_root=args.replay_root, nfe=args.nfe,
                           seeds=tuple(seed_list(args.seeds, args.seed)) if args.seeds else (),
                           modes=tuple(csv_list(args.modes)) or T.MODES)
    data = T.load_transfer_data(args.source, args.dataset, args.root, sorted(set(adapt + test)) or None, args.features)
    tcfg = train_config(args)
    log = (lambda s: print(s, file=sys.stderr))
    # the budget flags given; the others come from the fine-tuning budget of the adaptation minutes
    given = frozenset(k for a, k in _TRAIN_FIELDS if getattr(args, a, None) is not None)
    res = T.run_transfer(args.source, data, adapt, test, cfg, tcfg, args.out, log=log, given=given)
    res["dataset"], res["root"] = args.dataset, args.root
    res["command"] = " ".join(["exotraj"] + sys.argv[1:]) if sys.argv and "exotraj" in sys.argv[0] else None
    table = T.markdown_table(res)
    print(f"transfer {res['source']['model']} ({res['source']['run_dir']}) -> {args.dataset}: adapt on "
          f"{', '.join(res['adapt_subjects'])}, test on {', '.join(res['test_subjects'])} ({res['split']}, "
          f"{res['test_minutes']:.2f} min of test data)")
    print(table)
    if args.json:
        T.write_json(res, args.json)
    if args.markdown:
        Path(args.markdown).parent.mkdir(parents=True, exist_ok=True)
        Path(args.markdown).write_text(table + "\n")
    if args.png:
        T.plot_learning_curve(res, args.png)
    return 0


def register(sub) -> None:
    from exotraj.commands.options import add_budget_args, add_rehearsal_args

    p = sub.add_parser("transfer", help="a trained model on a new device: zero-shot, fine-tuned, from scratch "
                                        "per minutes of adaptation data")
    p.add_argument("--source", required=True, metavar="RUN_DIR", help="the trained model's run folder")
    p.add_argument("--dataset", default="exotraj", help="dataset reader name (default exotraj, the open format)")
    p.add_argument("--root", default=None, help="dataset folder")
    p.add_argument("--features", default=None,
                   help="feature preset or channel list of the adapted models (default: the source's; another "
                        "list transfers the trunk only)")
    p.add_argument("--adapt-subjects", required=True, help="comma-separated adaptation subjects")
    p.add_argument("--test-subjects", default=None, help="comma-separated test subjects (by-subject split)")
    p.add_argument("--adapt-minutes", default="0,1,2,5",
                   help="comma-separated minutes of adaptation data per adaptation subject, the first ones "
                        "in recording order; 0 = zero-shot, 'all' = all of it (default 0,1,2,5)")
    p.add_argument("--split", default="by-subject", choices=("by-subject", "by-time"),
                   help="by-subject: test on other people; by-time: test on the adaptation subjects' last part")
    p.add_argument("--test-fraction", type=float, default=0.4,
                   help="by-time: the last share of each subject's recording that is tested (default 0.4)")
    p.add_argument("--gap-s", type=float, default=5.0, help="by-time: seconds between adaptation and test data")
    p.add_argument("--val-fraction", type=float, default=0.2,
                   help="share of each adaptation subject's minutes held out for validation, as every "
                        "round(1/f)-th block spread over them (default 0.2)")
    p.add_argument("--val-block-s", type=float, default=5.0, help="length of a validation block (default 5 s)")
    p.add_argument("--seeds", default=None, help="comma-separated training seeds: every trained row runs per "
                                                 "seed, ade = mean, ade_std = spread (default: --seed)")
    p.add_argument("--modes", default=None, help="rows to run, of zero-shot,fine-tuned,from-scratch (default all)")
    p.add_argument("--nfe", type=int, default=None, help="NFE of every row (default: the source's)")
    p.add_argument("--refit-head-toward-parent", action="store_true",
                   help="fine-tuning: refit the anchored head's linear part on the adaptation data, ridge "
                        "toward the source's (strength chosen on validation)")
    p.add_argument("--l2sp", type=float, default=0.0, metavar="W",
                   help="fine-tuning: L2-SP penalty W * ||theta - theta_source||^2 (default 0: off)")
    add_rehearsal_args(p, "fine-tuning: ")
    p.add_argument("--freeze-encoder", action="store_true", help="fine-tune past the encoder only")
    p.add_argument("--refit-normalization", action="store_true",
                   help="fine-tune with the new data's normalisation (default: the source's)")
    p.add_argument("--finetune-lr", type=float, default=None,
                   help="learning rate of fine-tuning (default: --lr where given, else 3e-4)")
    p.add_argument("--stride", type=int, default=10, help="test window stride (default 10)")
    p.add_argument("--max-windows", type=int, default=None, help="cap on test windows (evenly spaced)")
    p.add_argument("--out", default=None, help="folder for the adapted runs (default: not saved)")
    p.add_argument("--json", default=None)
    p.add_argument("--markdown", default=None)
    p.add_argument("--png", default=None, help="learning-curve plot")
    add_budget_args(p)
    p.set_defaults(func=cmd_transfer)
