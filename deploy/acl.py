"""Zenoh access control for the deployment (the ``access_control`` section of a router config).

Who may do what, each node recognised by its TLS certificate's common name (mutual TLS):

| subject (certificate CN)     | may send into the router (ingress)                                   |
|------------------------------|----------------------------------------------------------------------|
| the base router (``base-router``) | everything (each router enforces the rules for its own clients) |
| robot ``<r>``'s router (``robot-router-<r>``) | everything on ``robots/<r>/**`` except put/delete on ``robots/*/cmd``, nothing else |
| the NLU service (``nlu``)    | put ``robots/*/cmd``; query robots, ``perception/*/build`` and ``/info``; |
|                              | subscribe ``robots/**`` (no robot liveliness token); serve           |
|                              | ``nlu/*/instruct``, announce ``nlu/*/alive``; find workers            |
| worker ``<w>`` (``perception-worker-<w>``) | serve ``perception/<w>/build`` and ``/info``, announce ``perception/<w>/alive``, |
|                              | show ``perception/<w>/building/**`` and ``/log``; query ``robots/*/obs/**``, |
|                              | ``robots/*/shows/**`` and ``robots/*/map/poses/**``, ask for ``robots/*/alive`` |
| shared worker names (``--worker-cn``, none by default) | the same for every worker name ``perception/*/...``: not bound to one worker |
| robot ``<r>`` (``robot-<r>``) | everything on ``robots/<r>/**`` except put/delete on ``robots/*/cmd`` |
| instruction clients          | query ``nlu/*/instruct``, ask for ``nlu/*/alive``, follow             |
|                              | ``robots/*/status``                                                  |
| with ``--ros-domain D``: the robots' agents and the ROS 2 nodes (``--ros-node-cn``) | everything on ROS 2 domain ``D``'s rmw_zenoh keys (``D/**``, ``@ros2_lv/D/**``): nobody else reads the robot's topics or hands nav2 a goal |

Anything else is denied (``default_permission: deny``), so a node with an unknown name, or
without a certificate, gets nothing through; what a router sends out (egress) to known nodes
is allowed. Each robot router has its own identity: a stolen robot key (router or agent)
writes only that robot's keys and commands no robot.
Each worker has its own identity too (``--worker w1 --worker w2``): worker A's key cannot serve,
announce or show anything as worker B, and the worker takes its name from its certificate
(shared/identity.py ``worker_name``).
Explicit deny beats explicit allow in Zenoh, which is how the robot's own
``robots/<r>/**`` grant is kept off ``cmd``.

    python -m deploy.acl --robot husky1 --worker w1 --write-routers > deploy/acl/access-control.json5   # + the router configs
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer
from pydantic import BaseModel

from shared.identity import worker_cn
from shared.keyspace import (
    ALL_KEYS,
    NLU,
    PERCEPTION,
    ROBOTS,
    alive_selector,
    build_key,
    build_selector,
    check_chunk,
    info_selector,
    instruct_selector,
    obs_tree,
    poses_tree,
    robot_selector,
    robot_tree,
    shows_tree,
    worker_alive_key,
    worker_info_key,
)
from shared.zenoh_config import ROUTER_PING_SELECTOR

ALL_MESSAGES = ["put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
                "liveliness_token", "liveliness_query", "declare_liveliness_subscriber"]
LIVELINESS = ["liveliness_token", "liveliness_query", "declare_liveliness_subscriber"]


class AclPlan(BaseModel):
    """The names (certificate common names) the rules are written for."""
    robots: list[str] = ["husky1"]
    routers: list[str] = ["base-router"]
    nlu: list[str] = ["nlu"]
    worker_names: list[str] = ["w1"]  # workers with their own identity: perception-worker-<w>, its own keys only
    workers: list[str] = []  # certificate names that may act as any worker (not bound to a name; opt-in)
    clients: list[str] = ["instruct-client"]
    ros_domain: int | None = None  # the ROS 2 domain the robots' agents read over rmw_zenoh (robot-agent ros)
    ros_nodes: list[str] = []  # certificate names of the robot's ROS 2 nodes on rmw_zenoh (TLS)

    @staticmethod
    def robot_cn(robot: str) -> str:
        return f"robot-{check_chunk(robot, 'robot name')}"

    @staticmethod
    def robot_router_cn(robot: str) -> str:
        return f"robot-router-{check_chunk(robot, 'robot name')}"


def _rule(rid: str, messages: list[str], keys: list[str], permission: str = "allow", flows=("ingress",)) -> dict:
    return {"id": rid, "permission": permission, "flows": list(flows), "messages": messages, "key_exprs": keys}


def access_control(plan: AclPlan = AclPlan()) -> dict[str, Any]:
    rules = [
        _rule("egress-to-known-nodes", ALL_MESSAGES, [ALL_KEYS], flows=("egress",)),
        _rule("router-link", ALL_MESSAGES, [ALL_KEYS]),
        _rule("known-nodes-ping-routers", ["query"], [ROUTER_PING_SELECTOR]),
        _rule("nlu-commands", ["put"], [robot_selector("cmd")]),
        _rule("nlu-reads", ["query", "declare_subscriber", "liveliness_query", "declare_liveliness_subscriber"],
              [robot_tree()]),
        _rule("nlu-asks-workers", ["query"], [build_selector(), info_selector()]),
        _rule("nlu-serves-instruct", ["declare_queryable", "reply"], [instruct_selector()]),
        _rule("worker-serves-build", ["declare_queryable", "reply"], [build_selector(), info_selector()]),
        _rule("worker-reads-obs", ["query"], [obs_tree(), shows_tree(), poses_tree()]),
        _rule("nlu-announces", ["liveliness_token", "put"], [alive_selector(NLU), f"{NLU}/*/world/{ALL_KEYS}"]),
        _rule("nlu-finds-workers", LIVELINESS, [alive_selector(PERCEPTION)]),
        _rule("worker-announces", ["liveliness_token"], [alive_selector(PERCEPTION)]),
        _rule("worker-shows-building", ["put"], [f"{PERCEPTION}/*/building/{ALL_KEYS}", f"{PERCEPTION}/*/log"]),
        _rule("nlu-log-lines", ["put"], [f"{NLU}/*/log"]),
        _rule("worker-finds-robots", ["liveliness_query"], [alive_selector(ROBOTS)]),
        _rule("client-instructs", ["query"], [instruct_selector()]),
        _rule("client-finds-nlu", ["liveliness_query"], [alive_selector(NLU)]),
        _rule("client-follows-status", ["declare_subscriber"], [robot_selector("status")]),
        _rule("nobody-but-nlu-commands", ["put", "delete"], [robot_selector("cmd")], permission="deny"),
    ]
    subjects = [
        {"id": "routers", "cert_common_names": plan.routers},
        {"id": "nlu", "cert_common_names": plan.nlu},
        {"id": "workers", "cert_common_names": plan.workers},
        {"id": "clients", "cert_common_names": plan.clients},
    ]
    known = ["egress-to-known-nodes", "known-nodes-ping-routers"]
    policies = [
        {"id": "routers", "rules": ["egress-to-known-nodes", "router-link"], "subjects": ["routers"]},
        {"id": "nlu", "rules": [*known, "nlu-commands", "nlu-reads", "nlu-asks-workers",
                                "nlu-serves-instruct", "nlu-announces", "nlu-finds-workers", "nlu-log-lines"], "subjects": ["nlu"]},
        {"id": "workers", "rules": [*known, "worker-serves-build", "worker-reads-obs",
                                    "worker-announces", "worker-shows-building", "worker-finds-robots", "nobody-but-nlu-commands"], "subjects": ["workers"]},
        {"id": "clients", "rules": [*known, "client-instructs", "client-finds-nlu",
                                    "client-follows-status", "nobody-but-nlu-commands"],
         "subjects": ["clients"]},
    ]
    if not plan.workers:  # no shared worker names: every worker has its own identity (below)
        subjects = [x for x in subjects if x["id"] != "workers"]
        policies = [x for x in policies if x["id"] != "workers"]
    for worker in plan.worker_names:  # each worker's own identity: its own keys, and the workers' reads
        wid = f"worker-{check_chunk(worker, 'worker name')}"
        own = f"{PERCEPTION}/{worker}"
        rules += [_rule(f"{wid}-serves-own-build", ["declare_queryable", "reply"], [build_key(worker), worker_info_key(worker)]),
                  _rule(f"{wid}-announces-itself", ["liveliness_token"], [worker_alive_key(worker)]),
                  _rule(f"{wid}-shows-own-building", ["put"], [f"{own}/building/{ALL_KEYS}", f"{own}/log"])]
        subjects.append({"id": wid, "cert_common_names": [worker_cn(worker)]})
        policies.append({"id": wid, "rules": [*known, f"{wid}-serves-own-build", f"{wid}-announces-itself",
                                              f"{wid}-shows-own-building", "worker-reads-obs", "worker-finds-robots",
                                              "nobody-but-nlu-commands"], "subjects": [wid]})
    for robot in plan.robots:
        sid = f"robot-{robot}"
        rules.append(_rule(f"{sid}-writes-own-keys", ALL_MESSAGES, [robot_tree(robot)]))
        # the robot records the NLU side of its run (robot_agent/recording/review.py): its own world models
        rules.append(_rule(f"{sid}-records-own-world-models", ["declare_subscriber"],
                           [f"{NLU}/*/world/{robot}", f"{PERCEPTION}/*/building/{robot}", f"{NLU}/*/log",
                            f"{PERCEPTION}/*/log"]))
        subjects.append({"id": sid, "cert_common_names": [plan.robot_cn(robot), plan.robot_router_cn(robot)]})
        policies.append({"id": sid, "rules": [*known, f"{sid}-writes-own-keys", f"{sid}-records-own-world-models",
                                              "nobody-but-nlu-commands"], "subjects": [sid]})
    if plan.ros_domain is not None:  # robot-agent ros: the robot's ROS 2 topics, tokens, nav2's services
        d = plan.ros_domain
        # both ways: '**' (the egress rule) matches no verbatim chunk: rmw_zenoh's '@ros2_lv' tokens, and the
        # '@adv' keys of the transient-local topics' publisher caches (/tf_static) and their detection
        rules.append(_rule(f"ros2-domain-{d}", ALL_MESSAGES, [f"{d}/{ALL_KEYS}", f"{d}/{ALL_KEYS}/@adv/{ALL_KEYS}",
                                                              f"@ros2_lv/{d}/{ALL_KEYS}"], flows=("ingress", "egress")))
        subjects.append({"id": "ros2-nodes", "cert_common_names": plan.ros_nodes or ["ros2-node"]})
        policies.append({"id": "ros2-nodes", "rules": [*known, f"ros2-domain-{d}", "nobody-but-nlu-commands"],
                         "subjects": ["ros2-nodes"]})
        for robot in plan.robots:
            next(p for p in policies if p["id"] == f"robot-{robot}")["rules"].append(f"ros2-domain-{d}")
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def config_text(plan: AclPlan = AclPlan()) -> str:
    head = ("// Generated by `python -m deploy.acl` (deploy/acl.py explains the rules). Merge into a\n"
            "// router with: cnlu-router ... --tls-dir DIR --tls-name NAME --acl deploy/acl/access-control.json5\n")
    return head + json.dumps({"access_control": access_control(plan)}, indent=2) + "\n"


ROUTER_CONFIGS = ("router-base.json5", "router-robot.json5")  # deploy/: they carry the committed section


def with_access_control(router_config: str, plan: AclPlan = AclPlan()) -> str:
    """A router config's text with its ``access_control`` section replaced by the generated one (the
    rest of the file, its comments included, unchanged): how the shipped router configs keep the
    committed access control (``python -m deploy.acl --write-routers``)."""
    body = json.dumps(access_control(plan), indent=2).split("\n")
    lines = router_config.split("\n")
    start = next(k for k, line in enumerate(lines) if line.startswith("  access_control: {"))
    end = next(k for k in range(start + 1, len(lines)) if lines[k] == "  },")
    lines[start + 1:end] = ["  " + line for line in body[1:-1]]
    return "\n".join(lines)


app = typer.Typer(add_completion=False, help=__doc__)


@app.command()
def main(robot: Annotated[list[str], typer.Option("--robot", help="robot name (repeatable)")] = ["husky1"],
         worker: Annotated[list[str], typer.Option("--worker", help="a perception worker with its own identity "
                                                   "perception-worker-<name> (repeatable)")] = ["w1"],
         worker_cn: Annotated[list[str], typer.Option("--worker-cn", help="certificate names that may act as any "
                                                      "perception worker (not bound to a worker name)")] = [],
         client_cn: Annotated[list[str], typer.Option("--client-cn", help="instruction client certificate names")] = ["instruct-client"],
         ros_domain: Annotated[int | None, typer.Option("--ros-domain", help="ROS 2 domain of the robots' rmw_zenoh "
                                                        "nodes: the robots' agents may use it (robot-agent ros)")] = None,
         ros_node_cn: Annotated[list[str], typer.Option("--ros-node-cn", help="certificate names of the robot's "
                                                        "ROS 2 nodes (with --ros-domain)")] = ["ros2-node"],
         write_routers: Annotated[bool, typer.Option("--write-routers", help="also write this section into the "
                                                     "shipped router configs (deploy/router-*.json5)")] = False) -> None:
    """Print the access_control config for these robots and names."""
    plan = AclPlan(robots=robot, worker_names=worker, workers=worker_cn, clients=client_cn, ros_domain=ros_domain, ros_nodes=ros_node_cn)
    typer.echo(config_text(plan), nl=False)
    if write_routers:
        for name in ROUTER_CONFIGS:
            path = Path(__file__).resolve().parent / name
            path.write_text(with_access_control(path.read_text(), plan))


if __name__ == "__main__":
    app()
