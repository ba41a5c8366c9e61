// Protocol-specific views.  Every protocol gets the generic live page (charts of every streamed channel, phases,
// controls, alarms) and the generic results page (the results JSON as tables, recorded signals, CSV export);
// a protocol module adds to them by registering hooks:
//
//   results(host, results, ctx)   render its own tables/plots above the generic tree (return true to hide the tree)
//   live(host, ctx)               -> {onFrame(frame), destroy()} an extra panel on the live page
//   trend(results, session)       -> [{metric, label, value, unit}] numbers tracked across visits (patient page)
//   defaultChannels(channels)     -> channel keys plotted first on the results page
//
// ctx: {session, protocol, patient, channels}.

const hooks = new Map();

export function registerProtocol(id, h) {
  hooks.set(id, { ...(hooks.get(id) || {}), ...h });
}

export function protocolHooks(id) {
  return hooks.get(id) || {};
}
