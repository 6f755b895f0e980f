/*---------------------------------------------------------------------------*\
  foamdem exchange: the OpenFOAM side of foamdem's wire format (src/fluid/openfoam/
  wire.rs is the Rust side and the reference; docs/openfoam.md documents it).

  One message = a 128-byte header + f64 arrays (little-endian):
     0  char[8]  magic "FOAMDEMX"
     8  u32      version (2)
    12  u32      kind: 1 init (eps), 2 step (eps, K, S), 3 state (U, grad p, p_dyn;
                 or the "checkpoint" layout of checkpoint.H), 4 stop, 5 error (payload:
                 message text), 6 save (answered by a checkpoint), 7 load (a checkpoint,
                 or a native solver's gas state in the "staggered" layout; answered by
                 the state)
    16  u64      step
    24  f64      time (s)
    32  f64      dt (s)
    40  u64      cell count
    48  u64      payload bytes
    56  u64      payload checksum, fnv1a() below (0: not computed; shared memory)
    64  char[32] field layout, e.g. "eps,K,S3" or "U3,gradp3,p"
    96  f64[4]   statistics (state: continuity error, pressure iterations,
                 last pressure residual, outer iterations)

  Transports: "file" (DIR/to_fluid.bin and DIR/from_fluid.bin, written to a
  temporary name and renamed; the reader removes the file it consumed) and "shm"
  (one memory-mapped file with two slots, each a sequence counter on its own
  cache line followed by a message; the writer publishes by storing the counter
  with release ordering after the message). Waits spin (yielding) up to 2 ms, then
  sleep 50 us between checks, and watch that foamdem is alive (the parent process, or
  the pid given with -parent when mpirun stands between them).

  In parallel (-parallel) every processor has its own exchange, named by the processor:
  PATH/processorN (a folder for file, a mapped file for shm), and carries its own cells
  in its own (local) order; foamdem maps them through the processors' cellProcAddressing.
\*---------------------------------------------------------------------------*/

#ifndef foamdemExchange_H
#define foamdemExchange_H

#include <cstdint>
#include <cstring>
#include <string>
#include <vector>
#include <stdexcept>
#include <fcntl.h>
#include <signal.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>
#include <sched.h>

namespace foamdem
{

static const char MAGIC[8] = {'F','O','A','M','D','E','M','X'};
static const uint32_t VERSION = 2;   // 2: save and load (checkpoints)
static const size_t HEADER = 128;
enum Kind : uint32_t { INIT = 1, STEP = 2, STATE = 3, STOP = 4, ERROR = 5, SAVE = 6, LOAD = 7 };

struct Message
{
    uint32_t kind = 0;
    uint64_t step = 0;
    double time = 0, dt = 0;
    uint64_t cells = 0;
    std::string layout;
    double stats[4] = {0, 0, 0, 0};
    std::vector<double> data;
    std::string text;   // ERROR payload
};

// FNV-1a 64 over little-endian 64-bit words in four interleaved lanes, tail bytes into
// lane 0 .. 3 by 8-byte chunk, lanes folded with FNV-1a; never 0 (wire.rs is the reference)
inline uint64_t fnv1a(const unsigned char* p, size_t n)
{
    const uint64_t basis = 1469598103934665603ULL, prime = 1099511628211ULL;
    uint64_t lane[4] = {basis, basis ^ 1, basis ^ 2, basis ^ 3};
    const size_t full = n/32*32;
    for (size_t i = 0; i < full; i += 32)
    {
        for (int k = 0; k < 4; ++k)
        {
            uint64_t w; std::memcpy(&w, p + i + 8*k, 8);
            lane[k] = (lane[k] ^ w)*prime;
        }
    }
    for (size_t i = full, k = 0; i < n; i += 8, ++k)
    {
        uint64_t w = 0; std::memcpy(&w, p + i, std::min<size_t>(8, n - i));
        lane[k] = (lane[k] ^ w)*prime;
    }
    uint64_t h = basis ^ uint64_t(n);
    for (int k = 0; k < 4; ++k) h = (h ^ lane[k])*prime;
    return h ? h : 1;
}

template<class T, class B> inline void put(B& b, size_t at, T v)
{
    std::memcpy(b.data() + at, &v, sizeof(T));
}
template<class T> inline T get(const unsigned char* b, size_t at)
{
    T v; std::memcpy(&v, b + at, sizeof(T)); return v;
}

inline size_t encodedSize(const Message& m)
{
    return HEADER + (m.kind == ERROR ? m.text.size() : m.data.size()*8);
}

// Encode into b[0, encodedSize(m)); checksum false writes 0 (shared memory)
inline void encodeTo(const Message& m, unsigned char* out, bool checksum)
{
    const size_t payload = encodedSize(m) - HEADER;
    std::memset(out, 0, HEADER);
    struct View { unsigned char* p; unsigned char* data() { return p; } } b{out};
    std::memcpy(b.data(), MAGIC, 8);
    put<uint32_t>(b, 8, VERSION);
    put<uint32_t>(b, 12, m.kind);
    put<uint64_t>(b, 16, m.step);
    put<double>(b, 24, m.time);
    put<double>(b, 32, m.dt);
    put<uint64_t>(b, 40, m.cells);
    put<uint64_t>(b, 48, payload);
    std::memcpy(b.data() + 64, m.layout.data(), std::min<size_t>(m.layout.size(), 32));
    for (int i = 0; i < 4; ++i) put<double>(b, 96 + 8*i, m.stats[i]);
    if (m.kind == ERROR) std::memcpy(b.data() + HEADER, m.text.data(), payload);
    else if (payload) std::memcpy(b.data() + HEADER, m.data.data(), payload);
    put<uint64_t>(b, 56, checksum ? fnv1a(b.data() + HEADER, payload) : 0);
}

inline std::vector<unsigned char> encode(const Message& m)
{
    std::vector<unsigned char> b(encodedSize(m), 0);
    encodeTo(m, b.data(), true);
    return b;
}

// Throws std::runtime_error with the cause on a bad message.
inline Message decode(const unsigned char* b, size_t n, const std::string& where)
{
    if (n < HEADER) throw std::runtime_error(where + ": truncated message (" + std::to_string(n) + " bytes, header is 128)");
    if (std::memcmp(b, MAGIC, 8) != 0) throw std::runtime_error(where + ": not a foamdem exchange message (magic)");
    const uint32_t version = get<uint32_t>(b, 8);
    if (version != VERSION)
        throw std::runtime_error(where + ": wire format version " + std::to_string(version)
            + ", this solver speaks version " + std::to_string(VERSION));
    Message m;
    m.kind = get<uint32_t>(b, 12);
    m.step = get<uint64_t>(b, 16);
    m.time = get<double>(b, 24);
    m.dt = get<double>(b, 32);
    m.cells = get<uint64_t>(b, 40);
    const uint64_t payload = get<uint64_t>(b, 48);
    if (n < HEADER + payload)
        throw std::runtime_error(where + ": truncated message (" + std::to_string(n - HEADER)
            + " payload bytes, header says " + std::to_string(payload) + ")");
    const uint64_t sum = get<uint64_t>(b, 56);
    if (sum != 0 && fnv1a(b + HEADER, payload) != sum)
        throw std::runtime_error(where + ": corrupted message (payload checksum mismatch)");
    char layout[33] = {0};
    std::memcpy(layout, b + 64, 32);
    m.layout = layout;
    for (int i = 0; i < 4; ++i) m.stats[i] = get<double>(b, 96 + 8*i);
    if (m.kind == ERROR) m.text.assign(reinterpret_cast<const char*>(b + HEADER), payload);
    else
    {
        m.data.resize(payload/8);
        if (payload) std::memcpy(m.data.data(), b + HEADER, payload);
    }
    return m;
}

// Spin (yielding the core) for up to 2 ms, so a fast answer costs no wake-up latency,
// then sleep 50 us between checks
inline void pauseBriefly(unsigned long long& waited_ns)
{
    static thread_local timespec start{0, 0};
    timespec now;
    clock_gettime(CLOCK_MONOTONIC, &now);
    if (waited_ns == 0) start = now;
    const unsigned long long elapsed =
        (now.tv_sec - start.tv_sec)*1000000000ULL + (now.tv_nsec - start.tv_nsec);
    if (elapsed < 2000000ULL)
    {
        sched_yield();
        waited_ns = elapsed > 0 ? elapsed : 1;
        return;
    }
    timespec ts{0, 50000};
    nanosleep(&ts, nullptr);
    clock_gettime(CLOCK_MONOTONIC, &now);
    waited_ns = (now.tv_sec - start.tv_sec)*1000000000ULL + (now.tv_nsec - start.tv_nsec);
}

class Exchange
{
    std::string transport_, dir_;
    pid_t parent_;
    // false with an explicit foamdem pid: under mpirun, the parent is mpirun's launcher
    bool watchParent_;
    double timeout_;
    // shm
    int fd_ = -1;
    unsigned char* map_ = nullptr;
    size_t mapSize_ = 0, slotIn_ = 0, slotOut_ = 0;

    void checkParent(unsigned long long waited_ns, const char* what) const
    {
        if ((watchParent_ && getppid() != parent_) || kill(parent_, 0) != 0)
            throw std::runtime_error(std::string("foamdem (pid ") + std::to_string(parent_)
                + ") is gone while waiting for " + what);
        if (waited_ns > timeout_*1e9)
            throw std::runtime_error(std::string("no ") + what + " from foamdem within "
                + std::to_string(timeout_) + " s");
    }

public:
    // shm layout: slot "to fluid" at 0, "from fluid" at slotOut; each slot = 64-byte
    // counter line + message of at most its capacity (given by foamdem in the file header page)
    // foamdem: its pid, or 0 for the parent process
    Exchange(const std::string& transport, const std::string& path, double timeout, pid_t foamdem = 0)
    :
        transport_(transport), dir_(path), parent_(foamdem > 0 ? foamdem : getppid()),
        watchParent_(foamdem <= 0), timeout_(timeout)
    {
        if (transport_ == "shm")
        {
            fd_ = ::open(path.c_str(), O_RDWR);
            if (fd_ < 0) throw std::runtime_error("cannot open shared memory file " + path);
            struct stat st;
            fstat(fd_, &st);
            mapSize_ = st.st_size;
            void* p = mmap(nullptr, mapSize_, PROT_READ | PROT_WRITE, MAP_SHARED, fd_, 0);
            if (p == MAP_FAILED) throw std::runtime_error("cannot map " + path);
            map_ = static_cast<unsigned char*>(p);
            // page 0: "FDXSHM01", u64 slot offsets (to fluid, from fluid), u64 capacities
            if (std::memcmp(map_, "FDXSHM01", 8) != 0)
                throw std::runtime_error(path + ": not a foamdem shared-memory exchange");
            slotIn_ = get<uint64_t>(map_, 8);
            slotOut_ = get<uint64_t>(map_, 16);
        }
        else if (transport_ != "file")
        {
            throw std::runtime_error("transport " + transport_ + ": file or shm");
        }
    }

    ~Exchange()
    {
        if (map_) munmap(map_, mapSize_);
        if (fd_ >= 0) ::close(fd_);
    }

    // Blocks until the message with sequence number `seq` (1, 2, ...) arrives.
    Message receive(uint64_t seq)
    {
        unsigned long long waited = 0, lastCheck = 0;
        if (transport_ == "file")
        {
            const std::string path = dir_ + "/to_fluid.bin";
            for (;;)
            {
                int fd = ::open(path.c_str(), O_RDONLY);
                if (fd >= 0)
                {
                    std::vector<unsigned char> b;
                    unsigned char chunk[1 << 16];
                    ssize_t r;
                    while ((r = ::read(fd, chunk, sizeof chunk)) > 0) b.insert(b.end(), chunk, chunk + r);
                    ::close(fd);
                    ::unlink(path.c_str());
                    return decode(b.data(), b.size(), path);
                }
                pauseBriefly(waited);
                if (waited - lastCheck > 10000000ULL) { lastCheck = waited; checkParent(waited, "coupling fields"); }
            }
        }
        volatile uint64_t* counter = reinterpret_cast<volatile uint64_t*>(map_ + slotIn_);
        for (;;)
        {
            if (__atomic_load_n(counter, __ATOMIC_ACQUIRE) >= seq)
            {
                const unsigned char* msg = map_ + slotIn_ + 64;
                const size_t cap = slotOut_ - slotIn_ - 64;
                return decode(msg, std::min<size_t>(cap, HEADER + get<uint64_t>(msg, 48)), "shared memory");
            }
            pauseBriefly(waited);
            if (waited - lastCheck > 10000000ULL) { lastCheck = waited; checkParent(waited, "coupling fields"); }
        }
    }

    void send(const Message& m, uint64_t seq)
    {
        if (transport_ == "file")
        {
            const std::vector<unsigned char> b = encode(m);
            const std::string tmp = dir_ + "/from_fluid.bin.tmp", path = dir_ + "/from_fluid.bin";
            int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
            if (fd < 0) throw std::runtime_error("cannot write " + tmp);
            size_t off = 0;
            while (off < b.size())
            {
                ssize_t w = ::write(fd, b.data() + off, b.size() - off);
                if (w <= 0) { ::close(fd); throw std::runtime_error("write failed: " + tmp); }
                off += w;
            }
            ::close(fd);
            if (::rename(tmp.c_str(), path.c_str()) != 0) throw std::runtime_error("rename failed: " + path);
            return;
        }
        if (slotOut_ + 64 + encodedSize(m) > mapSize_) throw std::runtime_error("shared memory slot too small for the state");
        encodeTo(m, map_ + slotOut_ + 64, false);
        volatile uint64_t* counter = reinterpret_cast<volatile uint64_t*>(map_ + slotOut_);
        __atomic_store_n(counter, seq, __ATOMIC_RELEASE);
    }
};

} // namespace foamdem

#endif
