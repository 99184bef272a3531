"""`./visirl service list|type|call` and `./visirl param list|get|set|dump` — the `ros2 service` and `ros2 param`
verbs, on rclpy alone."""

from __future__ import annotations

import importlib
import sys
import time

import yaml

from visirl_ros2cli.common import CliError, run_guarded, to_yaml, tool_node

DEFAULT_DISCOVERY_S = 3.0


def add_parsers(verbs) -> None:
    p = verbs.add_parser("service", help="list and call services (like ros2 service)",
                         description="List and call services, like `ros2 service`.")
    sub = p.add_subparsers(dest="service_verb", required=True, metavar="<list|type|call>")
    q = sub.add_parser("list", help="list the services in the graph", description="List the services in the graph.")
    q.add_argument("-t", "--show-types", action="store_true", help="show each service's type")
    q.add_argument("--include-parameter-services", action="store_true",
                   help="also list every node's parameter services (/NODE/get_parameters, ...)")
    q.add_argument("--spin-time", type=float, default=DEFAULT_DISCOVERY_S, help="discovery wait (s)")
    q.set_defaults(func=lambda a: run_guarded(cmd_service_list, a))
    q = sub.add_parser("type", help="print a service's type", description="Print the type of a service.")
    q.add_argument("service", help="service name, e.g. /sim/reset")
    q.add_argument("--spin-time", type=float, default=DEFAULT_DISCOVERY_S, help="discovery wait (s)")
    q.set_defaults(func=lambda a: run_guarded(cmd_service_type, a))
    q = sub.add_parser("call", help="call a service with a request given as YAML",
                       description="Call a service, e.g. `./visirl service call /sim/reset \"{seed: 7}\"` (the type "
                                   "comes from the graph unless given: `... /sim/reset visirl_msgs/srv/ResetEpisode "
                                   "\"{seed: 7}\"`), and print the response as YAML.")
    q.add_argument("service", help="service name, e.g. /sim/reset")
    q.add_argument("rest", nargs="*", metavar="[TYPE] [VALUES]", help="service type (optional), request as YAML")
    q.add_argument("--timeout", type=float, default=10.0, help="give up after this many seconds (default 10)")
    q.set_defaults(func=lambda a: run_guarded(cmd_service_call, a))

    p = verbs.add_parser("param", help="parameters of a running node (like ros2 param)",
                         description="List, get, set and dump the parameters of a running node, like `ros2 param`.")
    sub = p.add_subparsers(dest="param_verb", required=True, metavar="<list|get|set|dump>")
    q = sub.add_parser("list", help="list a node's parameters (all nodes' without NODE)")
    q.add_argument("node", nargs="?", help="node name, e.g. /mpc_node (default: every node)")
    q.add_argument("--param-type", action="store_true", help="show each parameter's type")
    q.set_defaults(func=lambda a: run_guarded(cmd_param_list, a))
    q = sub.add_parser("get", help="print one parameter's value")
    q.add_argument("node", help="node name, e.g. /mpc_node")
    q.add_argument("name", help="parameter name")
    q.set_defaults(func=lambda a: run_guarded(cmd_param_get, a))
    q = sub.add_parser("set", help="set a parameter (value as YAML: 20, 0.02, true, [1, 2], text)")
    q.add_argument("node", help="node name, e.g. /mpc_node")
    q.add_argument("name", help="parameter name")
    q.add_argument("value", help="new value as YAML")
    q.set_defaults(func=lambda a: run_guarded(cmd_param_set, a))
    q = sub.add_parser("dump", help="print a node's parameters as a ROS 2 parameters file")
    q.add_argument("node", help="node name, e.g. /mpc_node")
    q.set_defaults(func=lambda a: run_guarded(cmd_param_dump, a))
    for q in sub.choices.values():
        q.add_argument("--timeout", type=float, default=5.0, help="wait this long for the node (s)")


def _abs(name: str) -> str:
    return name if name.startswith("/") else "/" + name


PARAM_SERVICES = ("describe_parameters", "get_parameter_types", "get_parameters", "get_type_description",
                  "list_parameters", "set_parameters", "set_parameters_atomically")


def _services(node, spin_time: float) -> list[tuple[str, list[str]]]:
    deadline = time.monotonic() + spin_time
    last, stable_since = None, time.monotonic()
    while time.monotonic() < deadline:
        node.executor.spin_once(timeout_sec=0.05)
        now = sorted((n, sorted(t)) for n, t in node.get_service_names_and_types())
        if now != last:
            last, stable_since = now, time.monotonic()
        elif now and time.monotonic() - stable_since > 0.5:
            break
    own = node.get_fully_qualified_name()
    return [(n, t) for n, t in (last or []) if not n.startswith(own + "/")]


def get_service_class(type_name: str) -> type:
    """visirl_msgs/srv/ResetEpisode (or visirl_msgs/ResetEpisode) -> the service class."""
    parts = type_name.replace(".", "/").split("/")
    if len(parts) == 2:
        parts = [parts[0], "srv", parts[1]]
    if len(parts) != 3 or parts[1] != "srv":
        raise CliError(f"'{type_name}' is not a service type (pkg/srv/Name)")
    try:
        return getattr(importlib.import_module(f"{parts[0]}.srv"), parts[2])
    except (ImportError, AttributeError):
        raise CliError(f"unknown service type '{type_name}' (is its package built and sourced?)") from None


def cmd_service_list(args) -> int:
    with tool_node("service_list") as node:
        found = _services(node, args.spin_time)
    for name, types in found:
        if not args.include_parameter_services and name.rsplit("/", 1)[-1] in PARAM_SERVICES:
            continue
        print(f"{name} [{', '.join(types)}]" if args.show_types else name)
    return 0


def _service_type(node, name: str, spin_time: float) -> str:
    deadline = time.monotonic() + spin_time
    while True:
        types = dict(node.get_service_names_and_types()).get(name)
        if types:
            return types[0]
        if time.monotonic() > deadline:
            raise CliError(f"unknown service '{name}' (none seen within {spin_time:g} s; "
                           "`./visirl service list` shows what there is)")
        node.executor.spin_once(timeout_sec=0.05)


def cmd_service_type(args) -> int:
    with tool_node("service_type") as node:
        print(_service_type(node, _abs(args.service), args.spin_time))
    return 0


def cmd_service_call(args) -> int:
    from visirl_ros.msgtypes import message_to_dict, set_message_fields

    name = _abs(args.service)
    rest = list(args.rest)
    given = rest.pop(0) if rest and "/" in rest[0] and not rest[0].lstrip().startswith("{") else None
    if len(rest) > 1:
        raise CliError("give at most TYPE and one VALUES argument (quote the YAML)")
    try:
        values = yaml.safe_load(rest[0]) if rest and rest[0].strip() else {}
    except yaml.YAMLError as exc:
        raise CliError(f"request is not valid YAML: {str(exc).splitlines()[0]}") from None
    with tool_node("service_call") as node:
        cls = get_service_class(given or _service_type(node, name, args.timeout))
        request = set_message_fields(cls.Request(), values)
        client = node.create_client(cls, name)
        deadline = time.monotonic() + args.timeout
        while not client.service_is_ready():
            if time.monotonic() > deadline:
                raise CliError(f"service '{name}' did not become available within {args.timeout:g} s")
            node.executor.spin_once(timeout_sec=0.05)
        print(f"requester: making request: {message_to_dict(request)}", file=sys.stderr)
        future = client.call_async(request)
        while not future.done():
            if time.monotonic() > deadline:
                raise CliError(f"no response from '{name}' within {args.timeout:g} s")
            node.executor.spin_once(timeout_sec=0.05)
        print("response:")
        sys.stdout.write(to_yaml(message_to_dict(future.result())))
    return 0


# --- param -----------------------------------------------------------------------------------

_TYPES = {1: "boolean", 2: "integer", 3: "double", 4: "string", 5: "byte array", 6: "boolean array",
          7: "integer array", 8: "double array", 9: "string array"}


def _value_of(pv):
    """rcl_interfaces/ParameterValue -> Python value."""
    return [None, pv.bool_value, pv.integer_value, pv.double_value, pv.string_value, list(pv.byte_array_value),
            list(pv.bool_array_value), list(pv.integer_array_value), list(pv.double_array_value),
            list(pv.string_array_value)][pv.type]


def _call(node, srv_type, service: str, request, timeout: float):
    client = node.create_client(srv_type, service)
    deadline = time.monotonic() + timeout
    try:
        while not client.service_is_ready():
            if time.monotonic() > deadline:
                raise CliError(f"node '{service.rsplit('/', 1)[0]}' not found (its {service} did not answer "
                               f"within {timeout:g} s; `./visirl param list` shows the running nodes)")
            node.executor.spin_once(timeout_sec=0.05)
        future = client.call_async(request)
        while not future.done():
            if time.monotonic() > deadline:
                raise CliError(f"no answer from {service} within {timeout:g} s")
            node.executor.spin_once(timeout_sec=0.05)
        return future.result()
    finally:
        node.destroy_client(client)


def _list(node, target: str, timeout: float) -> list[str]:
    from rcl_interfaces.srv import ListParameters

    return sorted(_call(node, ListParameters, f"{target}/list_parameters", ListParameters.Request(), timeout)
                  .result.names)


def _get(node, target: str, names: list[str], timeout: float) -> list:
    from rcl_interfaces.srv import GetParameters

    return list(_call(node, GetParameters, f"{target}/get_parameters", GetParameters.Request(names=names),
                      timeout).values)


def _nodes(node, timeout: float) -> list[str]:
    deadline = time.monotonic() + min(timeout, 2.0)
    while time.monotonic() < deadline:
        node.executor.spin_once(timeout_sec=0.05)
    own = node.get_name()
    return sorted((ns.rstrip("/") + "/" + n) for n, ns in node.get_node_names_and_namespaces()
                  if n != own and not n.startswith("_"))


def cmd_param_list(args) -> int:
    with tool_node("param_list") as node:
        targets = [_abs(args.node)] if args.node else _nodes(node, args.timeout)
        for target in targets:
            names = _list(node, target, args.timeout)
            print(f"{target}:")
            values = _get(node, target, names, args.timeout) if args.param_type else []
            for i, n in enumerate(names):
                print(f"  {n}" + (f" (type: {_TYPES.get(values[i].type, 'not set')})" if values else ""))
    return 0


def cmd_param_get(args) -> int:
    target = _abs(args.node)
    with tool_node("param_get") as node:
        (value,) = _get(node, target, [args.name], args.timeout)
    if value.type == 0:
        raise CliError(f"{target} has no parameter '{args.name}'")
    print(f"{_TYPES[value.type].capitalize()} value is: {_value_of(value)}")
    return 0


def cmd_param_set(args) -> int:
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    target = _abs(args.node)
    try:
        value = yaml.safe_load(args.value) if args.value.strip() else ""
    except yaml.YAMLError:
        value = args.value
    if value is None or isinstance(value, dict):
        value = args.value
    with tool_node("param_set") as node:
        (current,) = _get(node, target, [args.name], args.timeout)
        if current.type == 0:
            raise CliError(f"{target} has no parameter '{args.name}' (`./visirl param list {target}`)")
        # A whole number for a double parameter is the double (as a user means `param set ... lr 1`).
        if current.type == 3 and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if current.type == 8 and isinstance(value, list):
            value = [float(v) for v in value]
        try:
            param = Parameter(args.name, value=value)
        except (TypeError, ValueError) as exc:
            raise CliError(f"value {args.value!r}: {exc}") from None
        result = _call(node, SetParameters, f"{target}/set_parameters",
                       SetParameters.Request(parameters=[param.to_parameter_msg()]), args.timeout).results[0]
    if not result.successful:
        print(f"Setting parameter failed: {result.reason}", file=sys.stderr)
        return 1
    print("Set parameter successful")
    return 0


def cmd_param_dump(args) -> int:
    target = _abs(args.node)
    with tool_node("param_dump") as node:
        names = _list(node, target, args.timeout)
        values = _get(node, target, names, args.timeout)
    params = {n: _value_of(v) for n, v in zip(names, values)}
    sys.stdout.write(yaml.safe_dump({target: {"ros__parameters": params}}, sort_keys=False))
    return 0
