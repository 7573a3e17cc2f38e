//! urcem's iceoryx2 service type: iceoryx2's `ipc::Service` with every POSIX shared-memory concept replaced by its
//! file-backed twin, so that every resource lives under the configured root path (a private 0700 directory,
//! [`crate::shm_root`]) and none in `/dev/shm`.
//!
//! Why not `ipc::Service` with a root path: its dynamic configs, data segments, connections, event state and the
//! per-domain node counter (`…global_mgmt`, created mode 0666) are POSIX shared memory, whose names cannot contain a
//! directory, so iceoryx2 only prefixes them and they stay in the world-listable, world-writable `/dev/shm`. The
//! file-backed twins are the same code iceoryx2 uses on targets without POSIX shared memory (`dynamic_storage::file`
//! is its persistent storage on Windows); on a tmpfs (`/run`, `$XDG_RUNTIME_DIR`, `/dev/shm/urcem-<uid>`) a mapped
//! file is the same page-cache memory as a POSIX segment.

use core::fmt::Debug;

use iceoryx2::unique_id_generator::unique_system_id::UniqueSystemId;
use iceoryx2_bb_elementary_traits::testing::abandonable::Abandonable;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
use iceoryx2_bb_lock_free::mpmc::counting_bit_set::RelocatableCountingBitSet;
use iceoryx2_cal::event::trigger::State;
use iceoryx2_cal::event::trigger::unix_datagram_socket::GenericUnixDatagramSocketTrigger;
use iceoryx2_cal::shm_allocator::bump_allocator::BumpAllocator;
use iceoryx2_cal::shm_allocator::pool_allocator::PoolAllocator;
use iceoryx2_cal::{
    arc_sync_policy, bag, dynamic_storage, hash, monitoring, reactor, resizable_shared_memory,
    serialize, shared_memory, static_storage, zero_copy_connection,
};

/// The iceoryx2 service type of every urcem port: single-threaded ports, all resources files under the root path.
#[derive(Debug, Clone)]
pub struct Service {}

type FileStorage<T> = dynamic_storage::file::Storage<T>;

impl iceoryx2::service::Service for Service {
    type StaticStorage = static_storage::file::Storage;
    type ConfigSerializer = serialize::recommended::Recommended;
    type PersistentDynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> = FileStorage<T>;
    type Bag = bag::recommended::Recommended;
    type DynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> = FileStorage<T>;
    type ServiceNameHasher = hash::recommended::Recommended;
    type SharedMemory = shared_memory::file::Memory<PoolAllocator>;
    type ResizableSharedMemory = resizable_shared_memory::dynamic::DynamicMemory<
        PoolAllocator,
        shared_memory::file::Memory<PoolAllocator>,
    >;
    type Connection = zero_copy_connection::file::Connection;
    type Event = GenericUnixDatagramSocketTrigger<
        RelocatableCountingBitSet,
        FileStorage<State<RelocatableCountingBitSet, ()>>,
    >;
    type Monitoring = monitoring::file_lock::FileLockMonitoring;
    type Reactor = reactor::recommended::Ipc;
    type ArcThreadSafetyPolicy<T: Send + Debug + Abandonable> =
        arc_sync_policy::single_threaded::SingleThreaded<T>;
    type BlackboardMgmt<KeyType: Send + Sync + Debug + ZeroCopySend + 'static> =
        FileStorage<KeyType>;
    type BlackboardPayload = shared_memory::file::Memory<BumpAllocator>;
    type UniqueId = UniqueSystemId;
}

impl iceoryx2::service::internal::ServiceInternal<Service> for Service {}
