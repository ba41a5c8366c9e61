// Every protocol's views: import this once; protocolHooks(id) returns what a protocol registered.
import "./device_check.js";
import "./work_rate.js";
import "./gait.js";
import "./vo2.js";
import "./fes.js";
import "./sckafo.js";

export { protocolHooks, registerProtocol } from "./registry.js";
export { recordTable, renderTree, keyLabel, valueText } from "./generic.js";
