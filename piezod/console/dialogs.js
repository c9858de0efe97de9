// Confirmations and the API key, as modal dialogs (the browser's own confirm() cannot say which button does what).

import { api } from "./api.js";

/** Ask; resolves true for OK. okLabel names what OK does ("Resume the queue"). */
export function confirmAction(text, okLabel = "OK") {
  const dialog = document.getElementById("confirm");
  document.getElementById("confirm-text").textContent = text;
  document.getElementById("confirm-ok").textContent = okLabel;
  dialog.returnValue = "";
  dialog.showModal();
  return new Promise((resolve) => {
    dialog.addEventListener("close", () => resolve(dialog.returnValue === "ok"), { once: true });
  });
}

/** Ask for the API key; resolves true once one is entered (kept for this tab only). */
export function askForKey(why = "This daemon needs its API key for changes.") {
  const dialog = document.getElementById("key-dialog");
  const input = document.getElementById("key-input");
  document.getElementById("key-why").textContent = why;
  input.value = "";
  dialog.returnValue = "";
  dialog.showModal();
  input.focus();
  return new Promise((resolve) => {
    dialog.addEventListener("close", () => {
      const ok = dialog.returnValue === "ok" && input.value.trim() !== "";
      if (ok) api.setKey(input.value.trim());
      input.value = "";
      resolve(ok);
    }, { once: true });
  });
}

/** Run a change (`estop`: a stop); without the key it asks for it first. Errors go to `show(message)`. */
export async function change(action, show, { estop = false } = {}) {
  show("");
  if (!(estop ? api.canEstop() : api.canChange()) && !(await askForKey())) {
    show("Not sent: this needs the API key.");
    return null;
  }
  try {
    return await action();
  } catch (err) {
    if (err.status === 401) {
      show(`${err.detail}: enter the key again.`);
      updateAccess();
    } else {
      show(err.detail || String(err));
    }
    return null;
  }
}

/** Enable the buttons that change things only when this page may, and say why where it may not. */
export function updateAccess() {
  const can = api.canChange();
  for (const button of document.querySelectorAll("button.change")) {
    const allowed = button.classList.contains("stop") ? api.canEstop() : can;
    button.disabled = !allowed || button.dataset.unavailable === "true";
    button.title = allowed ? button.dataset.why || "" : "read-only: this needs the API key";
  }
  document.getElementById("read-only").hidden = can;
  document.getElementById("read-only-what").textContent = api.canEstop()
    ? "(submit, pause, cancel, resume; ESTOP works without it)" : "(submit, pause, cancel, ESTOP, resume)";
  const access = document.getElementById("access");
  if (!api.keyRequired) access.textContent = "no API key needed";
  else access.textContent = api.key ? "API key set (forget it)" : "read-only: enter the API key";
}

/** Mark a change button as possible or not for a reason of its own (a job's state). */
export function available(button, yes, why = "") {
  const allowed = button.classList.contains("stop") ? api.canEstop() : api.canChange();
  button.dataset.unavailable = yes ? "false" : "true";
  button.dataset.why = yes ? "" : why;
  button.disabled = !yes || !allowed;
  button.title = !allowed ? "read-only: this needs the API key" : button.dataset.why;
}

/**
 * A job's pause, resume and cancel buttons (cancel asks first): `jobId()` is the job shown, `shown(job)`
 * takes the job as the API answers, `say(text)` shows what went wrong.
 */
export function wireJobButtons({ pause, resume, cancel }, jobId, shown, say) {
  const post = (what, id = jobId()) => change(async () => shown(await api.post(`/v1/jobs/${id}/${what}`)), say);
  pause.addEventListener("click", () => post("pause"));
  resume.addEventListener("click", () => post("resume"));
  cancel.addEventListener("click", async () => {
    const id = jobId();
    if (await confirmAction(`Cancel job #${id}? A running robot stops where it is.`, "Cancel the job")) {
      post("cancel", id);
    }
  });
}
