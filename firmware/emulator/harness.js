// The real RP2040 firmware image on the rp2040js emulator, closed loop against echolock's
// simulated instrument. Started by `firmware/emulate` as the child of `echolock board bridge`,
// which owns the simulated instrument and the pseudo-terminal: this process asks it for an ADC
// code at every sample (giving the DAC code the emulated MCP4725 holds), and passes the USB
// serial bytes both ways (the protocol: `echolock board bridge --help`).
//
// What is emulated: the Cortex-M0+ core (rp2040js' cycle counts, no flash wait states), the
// boot ROM's function table (the B1 ROM), boot2 running from flash, clocks and PLLs, the timer
// and its alarms, the watchdog (a trigger resets the chip, flash kept), I2C0 with a virtual
// MCP4725 (byte timing of a 400 kHz bus), the ADC (2 us per conversion), USB device mode with a
// CDC-ACM host, and the ADC's non-linearity of erratum RP2040-E11 (the four wide codes, as the
// firmware's correction assumes them; --adc-model ideal turns it off). What is not: the ROM's
// flash erase/program routines run as host functions (they take the datasheet's typical times
// in emulated time), the boot ROM's own copy of boot2 into SRAM (execution starts at boot2 in
// flash), core 1, DMA from flash, the ADC's other analogue errors (offset, gain, noise) beyond
// those the simulator models.
'use strict';

const fs = require('fs');

// ---------------------------------------------------------------------------------------
// Options.

const USAGE = `harness.js --elf FILE --bootrom FILE [--duration-s T] [--dac-address ADDR|none|nak]
    [--flash FILE] [--hang-at-s T] [--panic-at-s T] [--cut-power-at-program N] [--stats FILE]
    [--profile-until-s T] [--cycles-from-s T] [--adc-model e11|ideal]`;

function fail(message) {
  process.stderr.write(`firmware/emulate: ${message}\n`);
  process.exit(2);
}

function parseArgs(argv) {
  const o = {
    elf: null,
    bootrom: null,
    durationS: 30,
    dac: { kind: 'device', address: 0x60 },
    flash: null,
    hangAtS: null,
    cutPowerAtProgram: null,
    stats: null,
    profileUntilS: null,
    cyclesFromS: null,
    panicAtS: null,
    adcModel: 'e11',
    validateOnly: false,
  };
  const number = (name, text, test, allowed) => {
    const v = Number(text);
    if (text === undefined || text === '' || !Number.isFinite(v) || !test(v)) {
      fail(`${name} = ${JSON.stringify(text ?? '')}: must be ${allowed}`);
    }
    return v;
  };
  for (let i = 0; i < argv.length; i++) {
    const a = argv[i];
    const value = () => {
      if (i + 1 >= argv.length) fail(`${a}: needs a value (${USAGE})`);
      return argv[++i];
    };
    switch (a) {
      case '--validate-only': o.validateOnly = true; break;
      case '--elf': o.elf = value(); break;
      case '--bootrom': o.bootrom = value(); break;
      case '--flash': o.flash = value(); break;
      case '--stats': o.stats = value(); break;
      case '--duration-s':
        o.durationS = number(a, value(), (v) => v > 0 && v <= 3600, 'a number of seconds in (0, 3600]');
        break;
      case '--adc-model': {
        const t = value();
        if (t !== 'e11' && t !== 'ideal') {
          fail(`--adc-model = ${JSON.stringify(t)}: must be \`e11\` (the RP2040's four wide codes of erratum E11, the default) or \`ideal\` (the simulator's code as it is)`);
        }
        o.adcModel = t;
        break;
      }
      case '--cycles-from-s':
        o.cyclesFromS = number(a, value(), (v) => v >= 0, 'a number of seconds ≥ 0');
        break;
      case '--profile-until-s':
        o.profileUntilS = number(a, value(), (v) => v > 0, 'a number of seconds > 0');
        break;
      case '--panic-at-s':
        o.panicAtS = number(a, value(), (v) => v >= 0, 'a number of seconds ≥ 0');
        break;
      case '--hang-at-s':
        o.hangAtS = number(a, value(), (v) => v >= 0, 'a number of seconds ≥ 0');
        break;
      case '--cut-power-at-program':
        o.cutPowerAtProgram = number(a, value(), (v) => Number.isInteger(v) && v >= 1, 'a whole number ≥ 1 (the n-th flash program)');
        break;
      case '--dac-address': {
        const t = value();
        if (t === 'none') o.dac = { kind: 'none' };
        else if (t === 'nak') o.dac = { kind: 'nak', address: 0x60 };
        else {
          const v = /^0x[0-9a-f]+$/i.test(t) ? parseInt(t, 16) : /^[0-9]+$/.test(t) ? parseInt(t, 10) : NaN;
          if (!(v >= 0x08 && v <= 0x77)) {
            fail(`--dac-address = ${JSON.stringify(t)}: must be a 7-bit I2C address 0x08 … 0x77 (an MCP4725 answers at 0x60 … 0x67), \`none\` (no DAC on the bus) or \`nak\` (a DAC at 0x60 that refuses every data byte)`);
          }
          o.dac = { kind: 'device', address: v };
        }
        break;
      }
      default:
        fail(`unknown option ${JSON.stringify(a)} (${USAGE})`);
    }
  }
  if (o.validateOnly) process.exit(0);
  if (!o.elf) fail(`--elf: missing (${USAGE})`);
  if (!o.bootrom) fail(`--bootrom: missing (${USAGE})`);
  return o;
}

const opt = parseArgs(process.argv.slice(2));
const { Simulator, USBCDC, ConsoleLogger, LogLevel } = require('rp2040js');

// ---------------------------------------------------------------------------------------
// The link to `echolock board bridge` (stdin: answers, stdout: requests).

let inBuf = Buffer.alloc(0);
const chunk = Buffer.alloc(65536);
function readLine() {
  for (;;) {
    const nl = inBuf.indexOf(10);
    if (nl >= 0) {
      const line = inBuf.subarray(0, nl).toString();
      inBuf = inBuf.subarray(nl + 1);
      return line;
    }
    let n;
    try {
      n = fs.readSync(0, chunk, 0, chunk.length, null);
    } catch (e) {
      if (e.code === 'EAGAIN') continue;
      throw e;
    }
    if (n === 0) fail('the bridge closed the link');
    inBuf = Buffer.concat([inBuf, chunk.subarray(0, n)]);
  }
}
function send(line) {
  const b = Buffer.from(line + '\n');
  let off = 0;
  while (off < b.length) {
    try {
      off += fs.writeSync(1, b, off);
    } catch (e) {
      if (e.code !== 'EAGAIN') throw e;
    }
  }
}
function ask(line) {
  send(line);
  return readLine();
}

const ready = readLine().split(' ');
if (ready[0] !== 'ready') fail(`the bridge said ${JSON.stringify(ready.join(' '))} instead of ready`);
const firstAdc = Number(ready[1]);
const sampleRateHz = Number(ready[2]);
// The converters the firmware is built for (firmware/rp2040/src/hardware.rs) against the
// simulated ones: a mismatch would close the loop on the wrong scale.
const FIRMWARE_CONVERTERS = { dac_bits: 12, dac_full_scale_v: 3.3, amps_per_volt: 0.65, adc_bits: 12, adc_full_scale_v: 3.3 };
const simulated = {
  dac_bits: Number(ready[3]), dac_full_scale_v: Number(ready[4]), amps_per_volt: Number(ready[5]),
  adc_bits: Number(ready[6]), adc_full_scale_v: Number(ready[7]),
};
for (const k of Object.keys(FIRMWARE_CONVERTERS)) {
  if (Math.abs(simulated[k] - FIRMWARE_CONVERTERS[k]) > 1e-9) {
    fail(`the simulator's configuration has ${k} = ${simulated[k]}, the firmware's hardware ${FIRMWARE_CONVERTERS[k]}: use a configuration for the Pico's converters (firmware/emulator/pico.toml)`);
  }
}

// ---------------------------------------------------------------------------------------
// The image and the boot ROM.

const FLASH_SIZE = 2 * 1024 * 1024;
const SETTINGS_OFFSET = FLASH_SIZE - 4096;

function loadElf(path) {
  const b = fs.readFileSync(path);
  if (b.readUInt32BE(0) !== 0x7f454c46) fail(`--elf ${path}: not an ELF file`);
  const phoff = b.readUInt32LE(0x1c), phentsize = b.readUInt16LE(0x2a), phnum = b.readUInt16LE(0x2c);
  const image = new Uint8Array(FLASH_SIZE).fill(0xff);
  for (let i = 0; i < phnum; i++) {
    const o = phoff + i * phentsize;
    const type = b.readUInt32LE(o), off = b.readUInt32LE(o + 4), paddr = b.readUInt32LE(o + 12), filesz = b.readUInt32LE(o + 16);
    if (type !== 1 || filesz === 0) continue;
    if (paddr < 0x10000000 || paddr + filesz > 0x10000000 + FLASH_SIZE) continue;
    image.set(b.subarray(off, off + filesz), paddr - 0x10000000);
  }
  return image;
}

// The ELF's function symbols (for --profile-until-s: where the core spends its cycles).
function elfFunctions(path) {
  const b = fs.readFileSync(path);
  const shoff = b.readUInt32LE(0x20), shentsize = b.readUInt16LE(0x2e), shnum = b.readUInt16LE(0x30);
  const sections = [];
  for (let i = 0; i < shnum; i++) {
    const o = shoff + i * shentsize;
    sections.push({ type: b.readUInt32LE(o + 4), offset: b.readUInt32LE(o + 16), size: b.readUInt32LE(o + 20), link: b.readUInt32LE(o + 24) });
  }
  const out = [];
  for (const sh of sections) {
    if (sh.type !== 2) continue; // SHT_SYMTAB
    const str = sections[sh.link];
    for (let o = sh.offset; o < sh.offset + sh.size; o += 16) {
      const value = b.readUInt32LE(o + 4) & ~1, size = b.readUInt32LE(o + 8), info = b[o + 12];
      if ((info & 0xf) !== 2 || size === 0) continue; // STT_FUNC
      const n = b.readUInt32LE(o);
      const end = b.indexOf(0, str.offset + n);
      out.push({ value, size, name: b.toString('utf8', str.offset + n, end) });
    }
  }
  return out.sort((x, y) => x.value - y.value);
}
const profile = new Map();
const callers = new Map(); // the LR at the same moments: who called the leaf
function symbolOf(functions, pc) {
  let lo = 0, hi = functions.length - 1;
  while (lo <= hi) {
    const mid = (lo + hi) >> 1;
    const f = functions[mid];
    if (pc < f.value) hi = mid - 1;
    else if (pc >= f.value + f.size) lo = mid + 1;
    else return f.name;
  }
  return pc < 0x4000 ? 'boot ROM' : `0x${pc.toString(16)}`;
}

const rom = fs.readFileSync(opt.bootrom);
if (rom.length !== 16384) fail(`--bootrom ${opt.bootrom}: ${rom.length} bytes, a boot ROM has 16384`);
const romWords = new Uint32Array(16384 / 4);
for (let i = 0; i < romWords.length; i++) romWords[i] = rom.readUInt32LE(4 * i);
function romHalf(addr) {
  const w = romWords[addr >> 2];
  return addr & 2 ? w >>> 16 : w & 0xffff;
}
function setRomHalf(addr, v) {
  const i = addr >> 2;
  romWords[i] = addr & 2 ? (romWords[i] & 0xffff) | (v << 16) : (romWords[i] & 0xffff0000) | v;
}
function romFunction(code) {
  const c = code.charCodeAt(0) | (code.charCodeAt(1) << 8);
  for (let p = romHalf(0x14); romHalf(p) !== 0; p += 4) {
    if (romHalf(p) === c) return romHalf(p + 2) & ~1;
  }
  fail(`--bootrom: no ROM function ${code}`);
  return 0;
}
// The ROM's flash routines drive the QSPI flash through the SSI, which rp2040js does not
// model: they become host functions (a BKPT at their entry).
const HOST_FUNCTIONS = { IF: 0xf0, EX: 0xf1, RE: 0xf2, RP: 0xf3, FC: 0xf4, CX: 0xf5 };
for (const [code, bkpt] of Object.entries(HOST_FUNCTIONS)) setRomHalf(romFunction(code), 0xbe00 | bkpt);

const flash = loadElf(opt.elf);
if (opt.flash && fs.existsSync(opt.flash)) {
  const saved = fs.readFileSync(opt.flash);
  if (saved.length !== 4096) fail(`--flash ${opt.flash}: ${saved.length} bytes, the settings sector has 4096`);
  flash.set(saved, SETTINGS_OFFSET);
}
function saveFlash() {
  if (opt.flash) {
    const tmp = opt.flash + '.tmp';
    fs.writeFileSync(tmp, flash.subarray(SETTINGS_OFFSET, SETTINGS_OFFSET + 4096));
    fs.renameSync(tmp, opt.flash);
  }
}

// ---------------------------------------------------------------------------------------
// The chip, built anew at a watchdog reset (the flash and the DAC keep their contents).

const CYCLE_NS = 8; // 125 MHz
let sim, mcu, clock, cdc;
let timeBaseNs = 0; // emulated time of the current chip's power-up
const now = () => timeBaseNs + clock.nanos;

const events = []; // [time_s, text]
function note(text) {
  events.push([now() / 1e9, text]);
  process.stderr.write(`emulator: ${(now() / 1e9).toFixed(4)} s: ${text}\n`);
}

// The virtual MCP4725.
const dac = { code: null, writes: 0, naks: 0, history: [] };
const BIT_NS = 2500; // 400 kHz
function attachDac(i2c) {
  let bytes = [];
  let addressed = false;
  let reading = 0;
  const later = (ns, f) => clock.createAlarm(f).schedule(ns);
  i2c.onStart = () => later(BIT_NS, () => i2c.completeStart());
  i2c.onConnect = (address, mode) => {
    bytes = [];
    reading = 0;
    addressed = opt.dac.kind !== 'none' && address === opt.dac.address;
    later(9 * BIT_NS, () => i2c.completeConnect(addressed));
    if (!addressed) dac.naks++;
  };
  i2c.onWriteByte = (v) => {
    const ack = addressed && opt.dac.kind === 'device';
    if (ack) bytes.push(v);
    else dac.naks++;
    later(9 * BIT_NS, () => i2c.completeWrite(ack));
  };
  i2c.onReadByte = () => {
    const c = dac.code ?? 0;
    const regs = [0xc0, (c >> 4) & 0xff, (c & 0xf) << 4, 0x08, 0x00];
    const v = regs[Math.min(reading, 4)];
    reading++;
    later(9 * BIT_NS, () => i2c.completeRead(v));
  };
  i2c.onStop = () => {
    if (bytes.length === 2 && (bytes[0] & 0xc0) === 0) {
      setDac(((bytes[0] & 0x0f) << 8) | bytes[1]);
    } else if (bytes.length === 3 && (bytes[0] & 0xe0) === 0x40) {
      setDac((bytes[1] << 4) | (bytes[2] >> 4));
    } else if (bytes.length === 3 && (bytes[0] & 0xe0) === 0x60) {
      setDac((bytes[1] << 4) | (bytes[2] >> 4));
    }
    bytes = [];
    later(BIT_NS, () => i2c.completeStop());
  };
}
function setDac(code) {
  if (dac.code === null) note(`DAC: first write, code ${code}`);
  dac.code = code;
  dac.writes++;
  if (dac.history.length < 4096) dac.history.push([now() / 1e9, code]);
}

// The ADC: one simulated sample per sample interval; every conversion within an interval
// reads the same input (the simulator's ADC code: the firmware's four conversions of a sample
// all see that sample's level).
//
// RP2040-E11 (--adc-model e11, the default): the chip's transfer as the firmware's correction
// assumes it (echolock_board::hardware::rp2040_adc; the same model is its test's `e11_raw`):
// the codes 0x1FF, 0x5FF, 0x9FF and 0xDFF are each 1 + 9 ordinary code widths wide, the codes
// above each shifted down by 9, so that 4096 codes span 4132 ordinary widths over 0 … 3.3 V.
// The simulator's 12-bit code is taken at the centre of its bin (so the level is requantised:
// within half an ideal LSB of the simulated one).
const E11_WIDE_EXTRA_LSB = 9;
const E11_SPAN_LSB = 4096 + 4 * E11_WIDE_EXTRA_LSB;
function e11Raw(idealCode) {
  const x = ((idealCode + 0.5) * E11_SPAN_LSB) / 4096; // in ordinary code widths
  let start = 0; // where the run of ordinary codes from `first` begins (widths)
  let first = 0;
  for (let j = 0; j < 4; j++) {
    const wide = 0x1ff + 0x400 * j;
    const wideStart = start + (wide - first);
    if (x < wideStart) return first + Math.floor(x - start);
    if (x < wideStart + 1 + E11_WIDE_EXTRA_LSB) return wide;
    start = wideStart + 1 + E11_WIDE_EXTRA_LSB;
    first = wide + 1;
  }
  return Math.min(4095, first + Math.floor(x - start));
}
const adcRaw = opt.adcModel === 'e11' ? e11Raw : (c) => c;
const samplePeriodNs = 1e9 / sampleRateHz;
let lastSampleNs = null;
let currentAdc = firstAdc;
let samples = 0;
function attachAdc(adc) {
  adc.onADCRead = (channel) => {
    const t = now();
    if (lastSampleNs === null || t - lastSampleNs > 0.5 * samplePeriodNs) {
      const n = lastSampleNs === null ? 0 : Math.max(1, Math.round((t - lastSampleNs) / samplePeriodNs));
      // The code the DAC holds (mid-scale until the firmware first writes it).
      const code = dac.code ?? 2048;
      currentAdc = n === 0 ? currentAdc : Number(ask(`s ${code} ${n}`));
      lastSampleNs = lastSampleNs === null ? t : lastSampleNs + n * samplePeriodNs;
      samples++;
    }
    const value = channel === 0 ? adcRaw(currentAdc) : 0;
    clock.createAlarm(() => adc.completeADCRead(value, false)).schedule(2000);
  };
}

// Flash routines as host functions.
let programs = 0;
function onBreak(code) {
  const r = mcu.core.registers;
  const ret = () => { mcu.core.PC = r[14] & ~1; };
  switch (code) {
    case HOST_FUNCTIONS.IF: case HOST_FUNCTIONS.EX: case HOST_FUNCTIONS.FC: case HOST_FUNCTIONS.CX:
      ret();
      return;
    case HOST_FUNCTIONS.RE: {
      const [offset, count] = [r[0], r[1]];
      flash.fill(0xff, offset, Math.min(offset + count, FLASH_SIZE));
      mcu.flash.fill(0xff, offset, Math.min(offset + count, FLASH_SIZE));
      clock.tick(45e6 * Math.ceil(count / 4096)); // 45 ms per sector (W25Q16JV typical)
      note(`flash: erase ${count} bytes at 0x${offset.toString(16)}`);
      ret();
      return;
    }
    case HOST_FUNCTIONS.RP: {
      const [offset, src, count] = [r[0], r[1], r[2]];
      programs++;
      const cut = opt.cutPowerAtProgram === programs;
      // A cut lands half-way through the record (the page's bytes up to its last one that
      // is not 0xFF, which programming leaves as it is).
      let used = count;
      while (used > 0 && mcu.readUint8(src + used - 1) === 0xff) used--;
      const n = cut ? Math.floor(used / 2) : count;
      for (let i = 0; i < n; i++) {
        const b = mcu.readUint8(src + i);
        flash[offset + i] &= b; // programming only clears bits
        mcu.flash[offset + i] &= b;
      }
      clock.tick(0.4e6 * Math.ceil(count / 256)); // 0.4 ms per page
      if (cut) {
        note(`power cut while programming the flash (${n} of ${count} bytes written)`);
        finish('power-cut');
      }
      note(`flash: program ${count} bytes at 0x${offset.toString(16)}`);
      ret();
      return;
    }
    default:
      note(`breakpoint or undefined instruction 0x${code.toString(16)} at 0x${(mcu.core.PC - 2).toString(16)}: the core stops (a HardFault on a real chip)`);
      stopped = true;
  }
}

// The frames on the link, read as far as needed to time commands and their replies
// (echolock-protocol: 0x00 ‖ COBS(version ‖ seq ‖ message index ‖ … ‖ crc32) ‖ 0x00).
function varint(b, i) {
  let v = 0, shift = 0;
  while (i < b.length) {
    const x = b[i++];
    v += (x & 0x7f) * 2 ** shift;
    shift += 7;
    if (!(x & 0x80)) return [v, i];
  }
  return [null, i];
}
function cobsDecode(block) {
  const out = [];
  let i = 0;
  while (i < block.length) {
    const code = block[i++];
    for (let k = 1; k < code && i < block.length; k++) out.push(block[i++]);
    if (code < 0xff && i < block.length) out.push(0);
  }
  return out;
}
function frameScanner(onFrame) {
  let block = [];
  return (byte) => {
    if (byte !== 0) {
      if (block.length < 1024) block.push(byte);
      return;
    }
    if (block.length > 0) {
      const f = cobsDecode(block);
      const [seq, i] = varint(f, 1);
      const [index, j] = varint(f, i);
      const [first] = varint(f, j);
      onFrame(seq, index, first);
    }
    block = [];
  };
}
const link = { commands: [], replies: [], telemetry: 0, hello: 0, firstTelemetryS: null, toHostS: [] };
const scanFromHost = frameScanner((seq, index) => {
  if (index === 3 && link.commands.length < 1000) link.commands.push({ seq, at_s: now() / 1e9 });
});
const scanToHost = frameScanner((seq, index, first) => {
  // When every frame reached the host (for the gaps in the link: the largest one around a
  // rebuild of the method).
  if (link.toHostS.length < 200000) link.toHostS.push(now() / 1e9);
  if (index === 0) {
    link.telemetry++;
    if (link.firstTelemetryS === null) link.firstTelemetryS = now() / 1e9;
  }
  else if (index === 1) link.hello++;
  else if (index === 2 && link.replies.length < 1000) link.replies.push({ to_seq: first, at_s: now() / 1e9 });
});

// USB: the host side of the CDC-ACM link.
let enumerated = false;
const toHost = [];
let pendingOut = null;
let completeOut = () => {};
function attachUsb() {
  cdc = new USBCDC(mcu.usbCtrl);
  cdc.onDeviceConnected = () => {
    enumerated = true;
    note('USB: enumerated (CDC-ACM configured, DTR set)');
    clock.createAlarm(askSerialNumber).schedule(1e6);
  };
  // A bulk OUT buffer the firmware arms while the host has nothing to send waits (a real
  // host NAKs until it has data); rp2040js' host would complete it at once with nothing, or,
  // before it has read the descriptors, never.
  const read = mcu.usbCtrl.onEndpointRead;
  mcu.usbCtrl.onEndpointRead = (ep, size) => {
    if (ep !== 0 && (cdc.outEndpoint < 0 || ep === cdc.outEndpoint) && cdc.txFIFO.empty) {
      pendingOut = [ep, size];
      return;
    }
    read(ep, size);
  };
  pendingOut = null;
  completeOut = () => {
    if (pendingOut && !cdc.txFIFO.empty && cdc.outEndpoint >= 0) {
      const [ep, size] = pendingOut;
      pendingOut = null;
      read(ep, size);
    }
  };
  cdc.onSerialData = (buf) => {
    for (const b of buf) {
      toHost.push(b);
      scanToHost(b);
    }
  };
}

// The flash chip's unique ID (command 4Bh through the SSI, which rp2040js passes through
// without a flash behind it): answered here, the rest of the SSI left as rp2040js has it.
const FLASH_UNIQUE_ID = [0xe6, 0x60, 0x58, 0x38, 0x83, 0x1a, 0x2b, 0x2c];
const FLASH_UNIQUE_ID_HEX = FLASH_UNIQUE_ID.map((b) => b.toString(16).padStart(2, '0')).join('').toUpperCase();
function attachFlashId(ssi) {
  const DR0 = 0x60;
  const write = ssi.writeUint32.bind(ssi);
  const read = ssi.readUint32.bind(ssi);
  let step = -1; // bytes of a 4Bh command sent so far (-1: none running)
  const answers = [];
  ssi.writeUint32 = (offset, value) => {
    if (offset === DR0 && (step >= 0 || value === 0x4b)) {
      step++;
      answers.push(step >= 5 ? FLASH_UNIQUE_ID[step - 5] : 0);
      if (step === 12) step = -1;
      return;
    }
    write(offset, value);
  };
  ssi.readUint32 = (offset) => (offset === DR0 && answers.length ? answers.shift() : read(offset));
}

// The USB serial number (string descriptor 3), asked for once the device is configured.
let usbSerialNumber = null;
function askSerialNumber() {
  const usb = mcu.usbCtrl;
  const onWrite = usb.onEndpointWrite;
  usb.onEndpointWrite = (endpoint, buffer) => {
    if (endpoint === 0 && buffer.length >= 2 && buffer[1] === 3) {
      let text = '';
      for (let i = 2; i + 1 < buffer[0] && i + 1 < buffer.length; i += 2) text += String.fromCharCode(buffer[i] | (buffer[i + 1] << 8));
      usbSerialNumber = text;
      usb.onEndpointWrite = onWrite;
      note(`USB: serial number "${text}"`);
      return;
    }
    onWrite(endpoint, buffer);
  };
  // GET_DESCRIPTOR (string 3, US English).
  usb.sendSetupPacket(new Uint8Array([0x80, 0x06, 0x03, 0x03, 0x09, 0x04, 0xff, 0x00]));
}

let resets = 0;
let stopped = false;
function powerUp() {
  if (clock) timeBaseNs += clock.nanos;
  sim = new Simulator();
  mcu = sim.rp2040;
  clock = sim.clock;
  mcu.logger = new ConsoleLogger(LogLevel.Error);
  mcu.loadBootrom(romWords);
  mcu.flash.set(flash);
  mcu.onBreak = onBreak;
  attachDac(mcu.i2c[0]);
  attachFlashId(mcu.peripherals[0x18000]);
  attachAdc(mcu.adc);
  attachUsb();
  enumerated = false;
  const watchdog = mcu.peripherals[0x40058];
  watchdog.onWatchdogTrigger = () => {
    // Once: the chip resets now (rp2040js' periodic alarm would fire on and on).
    watchdog.timer.enable = false;
    watchdog.alarm.enable = false;
    if (watchdogPending) return;
    resets++;
    note(`watchdog: reset (DAC code ${dac.code})`);
    watchdogPending = true;
  };
  mcu.core.PC = 0x10000000; // boot2, in flash
  isrEntered = null;
  usbEntered = false;
}
let watchdogPending = false;

// ---------------------------------------------------------------------------------------
// Cycle accounting: the timer interrupt (TIMER_IRQ_0: exception 16) per sample.

const TIMER_EXCEPTION = 16;
// The USB interrupt (USBCTRL_IRQ, IRQ 5), which serves the host link: its cycles per run
// (the sample interrupt preempting it not counted), and the largest gap between two of its
// runs once the board is up.
const USB_EXCEPTION = 16 + 5;
let usbEntered = false;
let usbRunCycles = 0;
const usbIsr = { n: 0, total: 0, max: 0, maxAtS: 0 };
let isrEntered = null;
let isrCycles = 0;
const isr = { n: 0, total: 0, max: 0, maxAtS: 0, maxIndex: 0, list: [] };
// Each interrupt classed by what it ran (functions of the image the PC entered): a telemetry
// frame encoded; a period's last sample (its averages); a period's end processed in the
// interrupt itself (the main loop had not done it in time).
const MARKS = [
  // A frame encoded (the frame's encoder, or its serializer when the encoder is inlined):
  // in the sample interrupt, only telemetry is.
  ['telemetry', /echolock_protocol5frame6encode|echolock_protocol::frame::encode|Serialize\$u20\$for\$u20\$echolock_protocol\.\.message\.\.Frame/],
  ['period_end', /period_averages/],
  ['period_work', /process_period/],
];
const markRanges = (() => {
  const functions = elfFunctions(opt.elf);
  return MARKS.map(([name, re]) => {
    const f = functions.filter((x) => re.test(x.name));
    return { name, ranges: f.map((x) => [x.value, x.value + x.size]) };
  });
})();
let isrMarks = 0;
function markOf(pc) {
  let m = 0;
  for (let k = 0; k < markRanges.length; k++) {
    for (const [lo, hi] of markRanges[k].ranges) if (pc >= lo && pc < hi) m |= 1 << k;
  }
  return m;
}
const classes = new Map(); // class name → { count, total, max }
function classify(marks, c) {
  const names = markRanges.filter((_, k) => marks & (1 << k)).map((r) => r.name);
  // A period's work done in the interrupt is its own class, whatever else the sample did.
  const name = names.includes('period_work') ? 'period_work' : names.length ? names.join('+') : 'plain';
  const e = classes.get(name) ?? { count: 0, total: 0, max: 0 };
  e.count++;
  e.total += c;
  e.max = Math.max(e.max, c);
  classes.set(name, e);
}
let cycles = 0;
let idleCycles = 0;

function finish(reason) {
  // Flush what the board sent.
  flushToHost();
  saveFlash();
  const truth = ask('t').split(' ');
  const mean = isr.n ? isr.total / isr.n : 0;
  const sorted = isr.list.slice().sort((a, b) => a - b);
  const pct = (p) => (sorted.length ? sorted[Math.min(sorted.length - 1, Math.floor(p * sorted.length))] : 0);
  const stats = {
    reason,
    emulated_s: now() / 1e9,
    wall_s: (Date.now() - wallStart) / 1000,
    samples,
    sample_rate_hz: sampleRateHz,
    adc_model: opt.adcModel,
    watchdog_resets: resets,
    usb_enumerated: enumerated,
    usb_serial_number: usbSerialNumber,
    flash_unique_id: FLASH_UNIQUE_ID_HEX,
    dac: { kind: opt.dac.kind, address: opt.dac.address ?? null, code: dac.code, writes: dac.writes, naks: dac.naks, history: dac.history },
    interrupt_cycles: { count: isr.n, mean, max: isr.max, max_at_s: isr.maxAtS, max_index: isr.maxIndex, p50: pct(0.5), p99: pct(0.99), p999: pct(0.999) },
    // By what the interrupt ran (from --cycles-from-s on): `plain`, `telemetry`,
    // `period_end`, `period_end+telemetry`, `period_work` (a period's end processed in the
    // interrupt).
    interrupt_cycles_by_kind: Object.fromEntries(
      [...classes].map(([k, e]) => [k, { count: e.count, mean: e.total / e.count, max: e.max }]),
    ),
    interrupt_cycles_from_s: opt.cyclesFromS ?? 0,
    // The USB interrupt's runs (from power-up): cycles per run, without those of the sample
    // interrupt when it preempted one.
    usb_interrupt_cycles: { count: usbIsr.n, mean: usbIsr.n ? usbIsr.total / usbIsr.n : 0, max: usbIsr.max, max_at_s: usbIsr.maxAtS },
    cpu_cycles: cycles,
    sleeping_cycles: idleCycles,
    true_polarisation: Number(truth[0]),
    flash_programs: programs,
    link: {
      telemetry_frames: link.telemetry,
      // Emulated time from power-up (the last one, after a watchdog reset: the whole run's
      // clock) of the first telemetry frame the board sent.
      first_telemetry_s: link.firstTelemetryS,
      // Emulated time (s) at which each frame the board sent reached the host.
      to_host_s: link.toHostS,
      hello_frames: link.hello,
      commands: link.commands,
      replies: link.replies,
      // Emulated time from a command's arrival to its reply (ms).
      reply_ms: link.replies
        .map((r) => {
          const c = link.commands.filter((c) => c.seq === r.to_seq).pop();
          return c ? 1000 * (r.at_s - c.at_s) : null;
        })
        .filter((x) => x !== null),
    },
    events,
  };
  if (opt.stats) fs.writeFileSync(opt.stats, JSON.stringify(stats, null, 1));
  if (opt.profileUntilS !== null) {
    const functions = elfFunctions(opt.elf);
    const bySymbol = new Map();
    let total = 0;
    for (const [pc, n] of profile) {
      const name = symbolOf(functions, pc);
      bySymbol.set(name, (bySymbol.get(name) ?? 0) + n);
      total += n;
    }
    const top = [...bySymbol].sort((a, b) => b[1] - a[1]).slice(0, 25);
    process.stderr.write(`emulator: profile until ${opt.profileUntilS} s (${total} samples of the PC, one per 20000 instructions):\n`);
    for (const [name, n] of top) process.stderr.write(`  ${((100 * n) / total).toFixed(1).padStart(5)} %  ${name}\n`);
    const byCaller = new Map();
    for (const [lr, n] of callers) {
      const name = symbolOf(functions, lr);
      byCaller.set(name, (byCaller.get(name) ?? 0) + n);
    }
    process.stderr.write('emulator: the same samples by the function the link register points into:\n');
    for (const [name, n] of [...byCaller].sort((a, b) => b[1] - a[1]).slice(0, 12)) {
      process.stderr.write(`  ${((100 * n) / total).toFixed(1).padStart(5)} %  ${name}\n`);
    }
  }
  process.stderr.write(
    `emulator: ${reason} after ${stats.emulated_s.toFixed(3)} s emulated (${stats.wall_s.toFixed(1)} s wall): ` +
      `${samples} samples, sample interrupt ${isr.n}× mean ${mean.toFixed(0)} cycles, max ${isr.max}, ` +
      `DAC code ${dac.code} (${dac.writes} writes, ${dac.naks} NAKs), watchdog resets ${resets}, true |P| ${stats.true_polarisation.toFixed(5)}\n`,
  );
  process.exit(0);
}

function flushToHost() {
  while (toHost.length) {
    const part = toHost.splice(0, 512);
    send('w ' + Buffer.from(part).toString('hex'));
  }
}

// Bytes from the host wait here until the device is enumerated (the pseudo-terminal exists
// from the start; a Pico's /dev/ttyACM only once it enumerates) and while the CDC FIFO is
// full.
const fromHost = [];
function pollHost() {
  flushToHost();
  const h = ask('r');
  if (h !== '-') for (const b of Buffer.from(h, 'hex')) fromHost.push(b);
  if (enumerated) {
    while (fromHost.length && !cdc.txFIFO.full) {
      const b = fromHost.shift();
      cdc.sendSerialByte(b);
      scanFromHost(b);
    }
    completeOut();
  }
}

// ---------------------------------------------------------------------------------------
// Run.

const wallStart = Date.now();
powerUp();
const endNs = opt.durationS * 1e9;
const POLL_NS = 1e6; // the host's USB polling: every 1 ms of emulated time
let nextPollNs = POLL_NS;
let hung = false;
let panicked = false;
const panicHandler = opt.panicAtS === null ? null : elfFunctions(opt.elf).find((f) => f.name.includes('rust_begin_unwind'));
if (opt.panicAtS !== null && !panicHandler) fail('--panic-at-s: the image has no panic handler (rust_begin_unwind)');
while (now() < endNs) {
  if (opt.hangAtS !== null && !hung && now() >= opt.hangAtS * 1e9) {
    // A forced hang: the core spins with interrupts off (as in a wedged wait inside the
    // sample interrupt). Only the watchdog gets it out.
    hung = true;
    mcu.writeUint16(0x20040000, 0xe7fe); // b .
    mcu.core.PM = true;
    mcu.core.PC = 0x20040000;
    note('forced hang: the core spins at 0x20040000 with interrupts off');
  }
  if (panicHandler && !panicked && now() >= opt.panicAtS * 1e9) {
    // A panic wherever the core is: its handler entered as the panic machinery would.
    panicked = true;
    mcu.core.PC = panicHandler.value;
    note(`forced panic: the core enters the panic handler (DAC code ${dac.code})`);
  }
  const core = mcu.core;
  if (opt.profileUntilS !== null && now() < opt.profileUntilS * 1e9) {
    const pc = core.PC;
    profile.set(pc, (profile.get(pc) ?? 0) + 1);
    const lr = core.registers[14] & ~1;
    callers.set(lr, (callers.get(lr) ?? 0) + 1);
  }
  for (let i = 0; i < 20000 && !stopped; i++) {
    if (core.waiting) {
      const d = Math.min(clock.nanosToNextAlarm, Math.max(nextPollNs - now(), 0) + CYCLE_NS);
      clock.tick(d);
      idleCycles += d / CYCLE_NS;
      if (isrEntered !== null) isrCycles += d / CYCLE_NS;
    } else {
      const c = core.executeInstruction();
      cycles += c;
      clock.tick(c * CYCLE_NS);
      if (core.IPSR === USB_EXCEPTION) {
        if (!usbEntered) {
          usbEntered = true;
          usbRunCycles = 0;
        }
        usbRunCycles += c;
      } else if (usbEntered && core.IPSR === 0) {
        usbEntered = false;
        usbIsr.n++;
        usbIsr.total += usbRunCycles;
        if (usbRunCycles > usbIsr.max) {
          usbIsr.max = usbRunCycles;
          usbIsr.maxAtS = now() / 1e9;
        }
      }
      if (core.IPSR === TIMER_EXCEPTION) {
        if (isrEntered === null) {
          isrEntered = true;
          isrCycles = 0;
          isrMarks = 0;
        }
        isrCycles += c;
        isrMarks |= markOf(core.PC);
      } else if (isrEntered !== null) {
        isr.n++;
        isr.total += isrCycles;
        if (isrCycles > isr.max) {
          isr.max = isrCycles;
          isr.maxAtS = now() / 1e9;
          isr.maxIndex = isr.n;
        }
        if (isr.list.length < 200000) isr.list.push(isrCycles);
        if (now() >= (opt.cyclesFromS ?? 0) * 1e9) classify(isrMarks, isrCycles);
        isrEntered = null;
      }
    }
    if (watchdogPending) break;
  }
  if (stopped) finish('core stopped');
  if (watchdogPending) {
    watchdogPending = false;
    powerUp();
  }
  if (now() >= nextPollNs) {
    pollHost();
    nextPollNs = now() + POLL_NS;
  }
}
finish('duration reached');
