// Rover web ground station: the state socket, opened as soon as the page's head is
// read, while the map library and the page's script still load (they are deferred).
// The station asks the vehicle for telemetry when a socket opens, so the vehicle's
// first position is on its way while the page gets ready; app.js takes the socket
// over, with the latest state it brought.
"use strict";

(function () {
  const scheme = location.protocol === "https:" ? "wss" : "ws";
  const early = { ws: new WebSocket(`${scheme}://${location.host}/ws`), latest: null, openedMs: null };
  early.ws.onopen = () => {
    early.openedMs = Math.round(performance.now());
  };
  early.ws.onmessage = (event) => {
    early.latest = event;
  };
  window.roverEarlySocket = early;
})();
